<!-- Baxter (Rethink Robotics) for lfd-assembly: two 7-DOF arms, parallel grippers,
     wrist force/torque sensors, wrist cameras and a head RGB-D camera (Kinect stand-in).
     Kinematics follow DESIGN.md §7 (the Baxter URDF chain) exactly; geometry is primitive.
     The torso body frame IS the URDF torso (robot base) frame. See README.md. -->
<mujoco model="baxter">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="baxter">
      <joint axis="0 0 1" damping="0.5"/>
      <default class="big_joint">
        <!-- Torque limits 50 N m (S0-E1); gravity is compensated passively (gravcomp), like
             Baxter's own springs + gravity model, so it does not eat into these limits. -->
        <joint actuatorfrcrange="-50 50" damping="1.0"/>
      </default>
      <default class="wrist_joint">
        <joint actuatorfrcrange="-15 15" damping="0.2"/>
      </default>
      <default class="finger">
        <joint type="slide" range="0 0.04" damping="5" armature="0.01"/>
        <position kp="1500" kv="10" ctrlrange="0 0.04" forcerange="-25 25"/>
      </default>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" density="0"/>
      </default>
      <default class="collision">
        <geom group="3" density="0" rgba="0.2 0.6 0.9 0.4"/>
        <!-- Contact bits: 1 = static world (table, floor), 2 = brick parts (brick-brick),
             4 = gripper (fingers, palm), 8 = arm links, 16 = brick parts that may touch the
             world. Arms touch only the static world; the gripper touches the world and
             bricks; nothing on the robot touches itself (see README.md). -->
        <default class="arm_collision">
          <geom contype="8" conaffinity="1"/>
        </default>
        <default class="pad">
          <geom contype="4" conaffinity="3" condim="4" friction="1.5 0.02 0.001"
                solref="0.004 1" solimp="0.95 0.99 0.001"/>
        </default>
      </default>
    </default>
  </default>

  <asset>
    <!-- Baxter is red, but a desaturated red: the colour tracker must not take the arm for block A. -->
    <material name="baxter_red" rgba="0.50 0.34 0.33 1"/>
    <material name="baxter_dark" rgba="0.12 0.12 0.13 1"/>
    <material name="baxter_grey" rgba="0.55 0.56 0.58 1"/>
    <material name="baxter_screen" rgba="0.1 0.3 0.6 1" emission="0.3"/>
  </asset>

  <worldbody>
    <!-- Torso origin on a pedestal: table surfaces in the scenes sit 0.18 m below it. -->
    <body name="torso" pos="0 0 0.93" childclass="baxter">
      <geom class="visual" type="cylinder" fromto="0 0 -0.93 0 0 -0.08" size="0.09" material="baxter_dark"/>
      <geom class="visual" type="box" pos="0 0 -0.91" size="0.35 0.3 0.02" material="baxter_dark"/>
      <geom class="visual" type="box" pos="-0.02 0 0.05" size="0.13 0.16 0.14" material="baxter_dark"/>
      <geom class="visual" type="box" pos="-0.03 0 0.3" size="0.11 0.2 0.11" material="baxter_red"/>
      <geom class="visual" type="cylinder" fromto="0 0 0.4 0 0 0.62" size="0.04" material="baxter_grey"/>
      <body name="head" pos="0.06 0 0.686">
        <!-- Baxter's display; the RGB-D camera (Kinect stand-in) sits on a mast above it, high
             enough to see the table in front and a person ~2 m away across it. -->
        <geom class="visual" type="box" pos="0.03 0 0" quat="0.976 0 0.216 0" size="0.015 0.14 0.1" material="baxter_dark"/>
        <geom class="visual" type="box" pos="0.047 0 0" quat="0.976 0 0.216 0" size="0.001 0.12 0.08" material="baxter_screen"/>
        <geom class="visual" type="cylinder" fromto="0.01 0 0.09 0.01 0 0.344" size="0.015" material="baxter_grey"/>
        <geom class="visual" type="box" pos="0.028 0 0.369" size="0.03 0.125 0.022" material="baxter_dark"/>
        <camera name="head_camera" pos="0.06 0 0.364" xyaxes="0 -1 0 0.642788 0 0.766044" fovy="60"/>
      </body>
      <body name="right_arm_mount" pos="0.024645 -0.219645 0.118588" quat="0.92388 0 0 -0.382683">
        <geom class="visual" type="cylinder" size="0.075 0.02" pos="0 0 0.02" material="baxter_dark"/>
        <body name="right_upper_shoulder" pos="0.055695 0 0.011038" quat="1 0 0 0" gravcomp="1">
          <inertial pos="0 0 0.115175" mass="5.7" fullinertia="0.0527331 0.0527331 0.013965 0 0 0"/>
          <joint name="right_s0" class="big_joint" range="-1.70168 1.70168" armature="0.1"/>
          <geom class="visual" type="capsule" fromto="0 0 -0.04 0 0 0.27035" size="0.07" material="baxter_red"/>
          <geom class="visual" type="capsule" fromto="0 0 0.27035 0.069 0 0.27035" size="0.065" material="baxter_red"/>
          <body name="right_lower_shoulder" pos="0.069 0 0.27035" quat="0.707107 -0.707107 0 0" gravcomp="1">
            <inertial pos="0.051 0 0" mass="3.23" fullinertia="0.005814 0.00570741 0.00570741 0 0 0"/>
            <joint name="right_s1" class="big_joint" range="-2.147 1.047" armature="0.1"/>
            <geom class="visual" type="capsule" fromto="0 0 0 0.102 0 0" size="0.06" material="baxter_dark"/>
            <geom class="visual" type="capsule" fromto="0 0 -0.065 0 0 0.065" size="0.068" material="baxter_dark"/>
            <body name="right_upper_elbow" pos="0.102 0 0" quat="0.5 0.5 0.5 0.5" gravcomp="1">
              <inertial pos="0 0 0.13121" mass="4.31" fullinertia="0.0279932 0.0279932 0.00651888 0 0 0"/>
              <joint name="right_e0" class="big_joint" range="-3.05418 3.05418" armature="0.06"/>
              <geom class="visual" type="capsule" fromto="0 0 0 0 0 0.26242" size="0.055" material="baxter_red"/>
              <geom class="visual" type="capsule" fromto="0 0 0.26242 0.069 0 0.26242" size="0.055" material="baxter_red"/>
              <body name="right_lower_elbow" pos="0.069 0 0.26242" quat="0.5 -0.5 -0.5 -0.5" gravcomp="1">
                <inertial pos="0.051795 0 0" mass="2.07" fullinertia="0.0025875 0.00314483 0.00314483 0 0 0"/>
                <joint name="right_e1" class="big_joint" range="-0.05 2.618" armature="0.06"/>
                <geom class="visual" type="capsule" fromto="0 0 0 0.10359 0 0" size="0.05" material="baxter_dark"/>
                <geom class="visual" type="capsule" fromto="0 0 -0.06 0 0 0.06" size="0.058" material="baxter_dark"/>
                <body name="right_upper_forearm" pos="0.10359 0 0" quat="0.5 0.5 0.5 0.5" gravcomp="1">
                  <inertial pos="0 0 0.13535" mass="2.25" fullinertia="0.0148788 0.0148788 0.00227813 0 0 0"/>
                  <joint name="right_w0" class="wrist_joint" range="-3.059 3.059" armature="0.02"/>
                  <geom class="visual" type="capsule" fromto="0 0 0 0 0 0.2707" size="0.045" material="baxter_red"/>
                  <geom class="visual" type="capsule" fromto="0 0 0.2707 0.01 0 0.2707" size="0.045" material="baxter_red"/>
                  <geom class="arm_collision" type="capsule" fromto="0 0 0 0 0 0.2707" size="0.045"/>
                  <body name="right_lower_forearm" pos="0.01 0 0.2707" quat="0.5 -0.5 -0.5 -0.5" gravcomp="1">
                    <inertial pos="0.057987 0 0" mass="1.61" fullinertia="0.00142002 0.00251458 0.00251458 0 0 0"/>
                    <joint name="right_w1" class="wrist_joint" range="-1.5708 2.094" armature="0.02"/>
                    <geom class="visual" type="capsule" fromto="0 0 0 0.115975 0 0" size="0.042" material="baxter_dark"/>
                    <geom class="visual" type="capsule" fromto="0 0 -0.05 0 0 0.05" size="0.046" material="baxter_dark"/>
                    <geom class="arm_collision" type="capsule" fromto="0 0 0 0.115975 0 0" size="0.042"/>
                    <body name="right_wrist" pos="0.115975 0 0" quat="0.5 0.5 0.5 0.5" gravcomp="1">
                      <inertial pos="0 0 0.05" mass="0.35" fullinertia="0.000431667 0.000431667 0.00028 0 0 0"/>
                      <joint name="right_w2" class="wrist_joint" range="-3.059 3.059" armature="0.02"/>
                      <geom class="visual" type="capsule" fromto="0 0 0 0 0 0.1" size="0.04" material="baxter_grey"/>
                      <geom class="arm_collision" type="capsule" fromto="0 0 0 0 0 0.1" size="0.04"/>
                      <body name="right_hand" pos="0 0 0.11355" gravcomp="1">
                        <!-- URDF hand frame: the F/T sensor sits here, between W2 and the gripper -->
                        <inertial pos="0 0 0.025" mass="0.5" diaginertia="0.0006 0.0005 0.0004"/>
                        <site name="right_hand" size="0.006" rgba="1 1 0 1" group="4"/>
                        <site name="right_ft" size="0.004" rgba="0 1 1 1" group="4"/>
                        <site name="right_gripper" pos="0 0 0.055" size="0.004" rgba="1 0 1 1" group="4"/>
                        <geom class="visual" type="cylinder" size="0.04 0.008" pos="0 0 0.008" material="baxter_grey"/>
                        <geom class="visual" type="box" size="0.025 0.055 0.016" pos="0 0 0.024" material="baxter_dark"/>
                        <geom name="right_palm" class="pad" type="box" size="0.025 0.055 0.016" pos="0 0 0.024"/>
                        <geom class="visual" type="box" size="0.012 0.015 0.012" pos="0.037 0 0.022" material="baxter_grey"/>
                        <camera name="right_hand_camera" pos="0.04 0 0.035" quat="0 1 0 0" fovy="70"/>
                        <body name="right_gripper_l_finger" pos="0 0 0.04" gravcomp="1">
                          <joint name="right_gripper_l_finger_joint" class="finger" axis="0 1 0"/>
                          <geom class="visual" type="box" size="0.008 0.004 0.013" pos="0 0.008 0.013" material="baxter_grey"/>
                          <geom name="right_gripper_l_pad" class="pad" type="box" size="0.008 0.004 0.013" pos="0 0.008 0.013" mass="0.02"/>
                        </body>
                        <body name="right_gripper_r_finger" pos="0 0 0.04" gravcomp="1">
                          <joint name="right_gripper_r_finger_joint" class="finger" axis="0 -1 0"/>
                          <geom class="visual" type="box" size="0.008 0.004 0.013" pos="0 -0.008 0.013" material="baxter_grey"/>
                          <geom name="right_gripper_r_pad" class="pad" type="box" size="0.008 0.004 0.013" pos="0 -0.008 0.013" mass="0.02"/>
                        </body>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="left_arm_mount" pos="0.024645 0.219645 0.118588" quat="0.92388 0 0 0.382683">
        <geom class="visual" type="cylinder" size="0.075 0.02" pos="0 0 0.02" material="baxter_dark"/>
        <body name="left_upper_shoulder" pos="0.055695 0 0.011038" quat="1 0 0 0" gravcomp="1">
          <inertial pos="0 0 0.115175" mass="5.7" fullinertia="0.0527331 0.0527331 0.013965 0 0 0"/>
          <joint name="left_s0" class="big_joint" range="-1.70168 1.70168" armature="0.1"/>
          <geom class="visual" type="capsule" fromto="0 0 -0.04 0 0 0.27035" size="0.07" material="baxter_red"/>
          <geom class="visual" type="capsule" fromto="0 0 0.27035 0.069 0 0.27035" size="0.065" material="baxter_red"/>
          <body name="left_lower_shoulder" pos="0.069 0 0.27035" quat="0.707107 -0.707107 0 0" gravcomp="1">
            <inertial pos="0.051 0 0" mass="3.23" fullinertia="0.005814 0.00570741 0.00570741 0 0 0"/>
            <joint name="left_s1" class="big_joint" range="-2.147 1.047" armature="0.1"/>
            <geom class="visual" type="capsule" fromto="0 0 0 0.102 0 0" size="0.06" material="baxter_dark"/>
            <geom class="visual" type="capsule" fromto="0 0 -0.065 0 0 0.065" size="0.068" material="baxter_dark"/>
            <body name="left_upper_elbow" pos="0.102 0 0" quat="0.5 0.5 0.5 0.5" gravcomp="1">
              <inertial pos="0 0 0.13121" mass="4.31" fullinertia="0.0279932 0.0279932 0.00651888 0 0 0"/>
              <joint name="left_e0" class="big_joint" range="-3.05418 3.05418" armature="0.06"/>
              <geom class="visual" type="capsule" fromto="0 0 0 0 0 0.26242" size="0.055" material="baxter_red"/>
              <geom class="visual" type="capsule" fromto="0 0 0.26242 0.069 0 0.26242" size="0.055" material="baxter_red"/>
              <body name="left_lower_elbow" pos="0.069 0 0.26242" quat="0.5 -0.5 -0.5 -0.5" gravcomp="1">
                <inertial pos="0.051795 0 0" mass="2.07" fullinertia="0.0025875 0.00314483 0.00314483 0 0 0"/>
                <joint name="left_e1" class="big_joint" range="-0.05 2.618" armature="0.06"/>
                <geom class="visual" type="capsule" fromto="0 0 0 0.10359 0 0" size="0.05" material="baxter_dark"/>
                <geom class="visual" type="capsule" fromto="0 0 -0.06 0 0 0.06" size="0.058" material="baxter_dark"/>
                <body name="left_upper_forearm" pos="0.10359 0 0" quat="0.5 0.5 0.5 0.5" gravcomp="1">
                  <inertial pos="0 0 0.13535" mass="2.25" fullinertia="0.0148788 0.0148788 0.00227813 0 0 0"/>
                  <joint name="left_w0" class="wrist_joint" range="-3.059 3.059" armature="0.02"/>
                  <geom class="visual" type="capsule" fromto="0 0 0 0 0 0.2707" size="0.045" material="baxter_red"/>
                  <geom class="visual" type="capsule" fromto="0 0 0.2707 0.01 0 0.2707" size="0.045" material="baxter_red"/>
                  <geom class="arm_collision" type="capsule" fromto="0 0 0 0 0 0.2707" size="0.045"/>
                  <body name="left_lower_forearm" pos="0.01 0 0.2707" quat="0.5 -0.5 -0.5 -0.5" gravcomp="1">
                    <inertial pos="0.057987 0 0" mass="1.61" fullinertia="0.00142002 0.00251458 0.00251458 0 0 0"/>
                    <joint name="left_w1" class="wrist_joint" range="-1.5708 2.094" armature="0.02"/>
                    <geom class="visual" type="capsule" fromto="0 0 0 0.115975 0 0" size="0.042" material="baxter_dark"/>
                    <geom class="visual" type="capsule" fromto="0 0 -0.05 0 0 0.05" size="0.046" material="baxter_dark"/>
                    <geom class="arm_collision" type="capsule" fromto="0 0 0 0.115975 0 0" size="0.042"/>
                    <body name="left_wrist" pos="0.115975 0 0" quat="0.5 0.5 0.5 0.5" gravcomp="1">
                      <inertial pos="0 0 0.05" mass="0.35" fullinertia="0.000431667 0.000431667 0.00028 0 0 0"/>
                      <joint name="left_w2" class="wrist_joint" range="-3.059 3.059" armature="0.02"/>
                      <geom class="visual" type="capsule" fromto="0 0 0 0 0 0.1" size="0.04" material="baxter_grey"/>
                      <geom class="arm_collision" type="capsule" fromto="0 0 0 0 0 0.1" size="0.04"/>
                      <body name="left_hand" pos="0 0 0.11355" gravcomp="1">
                        <!-- URDF hand frame: the F/T sensor sits here, between W2 and the gripper -->
                        <inertial pos="0 0 0.025" mass="0.5" diaginertia="0.0006 0.0005 0.0004"/>
                        <site name="left_hand" size="0.006" rgba="1 1 0 1" group="4"/>
                        <site name="left_ft" size="0.004" rgba="0 1 1 1" group="4"/>
                        <site name="left_gripper" pos="0 0 0.055" size="0.004" rgba="1 0 1 1" group="4"/>
                        <geom class="visual" type="cylinder" size="0.04 0.008" pos="0 0 0.008" material="baxter_grey"/>
                        <geom class="visual" type="box" size="0.025 0.055 0.016" pos="0 0 0.024" material="baxter_dark"/>
                        <geom name="left_palm" class="pad" type="box" size="0.025 0.055 0.016" pos="0 0 0.024"/>
                        <geom class="visual" type="box" size="0.012 0.015 0.012" pos="0.037 0 0.022" material="baxter_grey"/>
                        <camera name="left_hand_camera" pos="0.04 0 0.035" quat="0 1 0 0" fovy="70"/>
                        <body name="left_gripper_l_finger" pos="0 0 0.04" gravcomp="1">
                          <joint name="left_gripper_l_finger_joint" class="finger" axis="0 1 0"/>
                          <geom class="visual" type="box" size="0.008 0.004 0.013" pos="0 0.008 0.013" material="baxter_grey"/>
                          <geom name="left_gripper_l_pad" class="pad" type="box" size="0.008 0.004 0.013" pos="0 0.008 0.013" mass="0.02"/>
                        </body>
                        <body name="left_gripper_r_finger" pos="0 0 0.04" gravcomp="1">
                          <joint name="left_gripper_r_finger_joint" class="finger" axis="0 -1 0"/>
                          <geom class="visual" type="box" size="0.008 0.004 0.013" pos="0 -0.008 0.013" material="baxter_grey"/>
                          <geom name="left_gripper_r_pad" class="pad" type="box" size="0.008 0.004 0.013" pos="0 -0.008 0.013" mass="0.02"/>
                        </body>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- Per arm joint: an integrated-velocity position servo (ctrl = target speed, clamped to
         Baxter's speed limit; act = the interpolated joint target, clamped to the joint
         limits), a velocity servo driven with the same speed (damping feed-forward) and a
         torque motor for the inertial feed-forward M(q) a of the target's acceleration.
         Their sum is clamped to the joint torque limit by actuatorfrcrange. -->
    <!-- Target servos: ctrl = target speed (rad/s), act = joint target (rad). -->
    <intvelocity name="right_s0" joint="right_s0" kp="2800" ctrlrange="-2 2" actrange="-1.70168 1.70168"/>
    <intvelocity name="right_s1" joint="right_s1" kp="2800" ctrlrange="-2 2" actrange="-2.147 1.047"/>
    <intvelocity name="right_e0" joint="right_e0" kp="2000" ctrlrange="-2 2" actrange="-3.05418 3.05418"/>
    <intvelocity name="right_e1" joint="right_e1" kp="2000" ctrlrange="-2 2" actrange="-0.05 2.618"/>
    <intvelocity name="right_w0" joint="right_w0" kp="500" ctrlrange="-4 4" actrange="-3.059 3.059"/>
    <intvelocity name="right_w1" joint="right_w1" kp="500" ctrlrange="-4 4" actrange="-1.5708 2.094"/>
    <intvelocity name="right_w2" joint="right_w2" kp="300" ctrlrange="-4 4" actrange="-3.059 3.059"/>
    <intvelocity name="left_s0" joint="left_s0" kp="2800" ctrlrange="-2 2" actrange="-1.70168 1.70168"/>
    <intvelocity name="left_s1" joint="left_s1" kp="2800" ctrlrange="-2 2" actrange="-2.147 1.047"/>
    <intvelocity name="left_e0" joint="left_e0" kp="2000" ctrlrange="-2 2" actrange="-3.05418 3.05418"/>
    <intvelocity name="left_e1" joint="left_e1" kp="2000" ctrlrange="-2 2" actrange="-0.05 2.618"/>
    <intvelocity name="left_w0" joint="left_w0" kp="500" ctrlrange="-4 4" actrange="-3.059 3.059"/>
    <intvelocity name="left_w1" joint="left_w1" kp="500" ctrlrange="-4 4" actrange="-1.5708 2.094"/>
    <intvelocity name="left_w2" joint="left_w2" kp="300" ctrlrange="-4 4" actrange="-3.059 3.059"/>
    <!-- Velocity servos: ctrl = the same target speed (damping feed-forward). -->
    <velocity name="right_s0_vel" joint="right_s0" kv="120" ctrlrange="-2 2"/>
    <velocity name="right_s1_vel" joint="right_s1" kv="120" ctrlrange="-2 2"/>
    <velocity name="right_e0_vel" joint="right_e0" kv="50" ctrlrange="-2 2"/>
    <velocity name="right_e1_vel" joint="right_e1" kv="50" ctrlrange="-2 2"/>
    <velocity name="right_w0_vel" joint="right_w0" kv="8" ctrlrange="-4 4"/>
    <velocity name="right_w1_vel" joint="right_w1" kv="8" ctrlrange="-4 4"/>
    <velocity name="right_w2_vel" joint="right_w2" kv="5" ctrlrange="-4 4"/>
    <velocity name="left_s0_vel" joint="left_s0" kv="120" ctrlrange="-2 2"/>
    <velocity name="left_s1_vel" joint="left_s1" kv="120" ctrlrange="-2 2"/>
    <velocity name="left_e0_vel" joint="left_e0" kv="50" ctrlrange="-2 2"/>
    <velocity name="left_e1_vel" joint="left_e1" kv="50" ctrlrange="-2 2"/>
    <velocity name="left_w0_vel" joint="left_w0" kv="8" ctrlrange="-4 4"/>
    <velocity name="left_w1_vel" joint="left_w1" kv="8" ctrlrange="-4 4"/>
    <velocity name="left_w2_vel" joint="left_w2" kv="5" ctrlrange="-4 4"/>
    <!-- Torque feed-forward: ctrl = M(q) times the target's acceleration (N m). -->
    <motor name="right_s0_ff" joint="right_s0" ctrlrange="-50 50"/>
    <motor name="right_s1_ff" joint="right_s1" ctrlrange="-50 50"/>
    <motor name="right_e0_ff" joint="right_e0" ctrlrange="-50 50"/>
    <motor name="right_e1_ff" joint="right_e1" ctrlrange="-50 50"/>
    <motor name="right_w0_ff" joint="right_w0" ctrlrange="-15 15"/>
    <motor name="right_w1_ff" joint="right_w1" ctrlrange="-15 15"/>
    <motor name="right_w2_ff" joint="right_w2" ctrlrange="-15 15"/>
    <motor name="left_s0_ff" joint="left_s0" ctrlrange="-50 50"/>
    <motor name="left_s1_ff" joint="left_s1" ctrlrange="-50 50"/>
    <motor name="left_e0_ff" joint="left_e0" ctrlrange="-50 50"/>
    <motor name="left_e1_ff" joint="left_e1" ctrlrange="-50 50"/>
    <motor name="left_w0_ff" joint="left_w0" ctrlrange="-15 15"/>
    <motor name="left_w1_ff" joint="left_w1" ctrlrange="-15 15"/>
    <motor name="left_w2_ff" joint="left_w2" ctrlrange="-15 15"/>
    <!-- Gripper fingers: ctrl = per-finger opening (m). -->
    <position name="right_gripper_l" class="finger" joint="right_gripper_l_finger_joint"/>
    <position name="right_gripper_r" class="finger" joint="right_gripper_r_finger_joint"/>
    <position name="left_gripper_l" class="finger" joint="left_gripper_l_finger_joint"/>
    <position name="left_gripper_r" class="finger" joint="left_gripper_r_finger_joint"/>
  </actuator>

  <!-- nsample: MuJoCo keeps each wrist reading's last 10 samples (one 10 ms control chunk),
       so the simulator reports their mean without a Python loop over the 1 kHz steps. -->
  <sensor>
    <force name="right_ft_force" site="right_ft" nsample="10"/>
    <torque name="right_ft_torque" site="right_ft" nsample="10"/>
    <force name="left_ft_force" site="left_ft" nsample="10"/>
    <torque name="left_ft_torque" site="left_ft" nsample="10"/>
  </sensor>

  <keyframe>
    <!-- Baxter's "neutral" pose (baxter_interface move_to_neutral), grippers open. -->
    <key name="home" qpos="0 -0.55 0 0.75 0 1.26 0 0.04 0.04 0 -0.55 0 0.75 0 1.26 0 0.04 0.04"
         act="0 -0.55 0 0.75 0 1.26 0 0 -0.55 0 0.75 0 1.26 0"
         ctrl="0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0.04 0.04 0.04 0.04"/>
  </keyframe>
</mujoco>
