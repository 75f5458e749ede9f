<!-- Teaching scene: the robot and table as the head camera (Kinect stand-in) sees them,
     with a person-sized puppet of mocap capsules standing across the table ~2 m from the
     camera, facing the robot, and the teacher's own red block (mocap, carried by the
     teacher's hand) and blue target block. Puppet parts never collide; the teacher
     poses them with Simulator.set_mocap / pose_puppet (base-frame coordinates). -->
<mujoco model="baxter_teach">
  <include file="baxter.xml"/>

  <!-- 1 ms step; implicitfast integrates the servo damping implicitly (stiff position servos);
       elliptic friction cones with a high impratio keep grasped bricks from creeping. -->
  <option timestep="0.001" integrator="implicitfast" cone="elliptic" impratio="10"
          iterations="50" ls_iterations="20"/>

  <statistic center="0.6 0 0.9" extent="2"/>

  <visual>
    <!-- Shadows cost ~5x render time on llvmpipe: off; no multisampling either. The
         offscreen buffer bounds the largest image (overview videos up to 1280x960). -->
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="1280" offheight="960" azimuth="150" elevation="-25"/>
    <!-- znear/zfar are fractions of the extent (2 m): clip planes at 0.02 m and 50 m. -->
    <map znear="0.01" zfar="25"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
  </visual>

  <default>
    <default class="puppet">
      <geom contype="0" conaffinity="0" density="0" group="1"/>
    </default>
    <default class="static">
      <!-- The static world (bit 1) touches the gripper (4), arm links (8) and the brick parts
           that may touch the world (16) - not brick walls, so an upright brick rests on one
           thin base plate (4 contacts) instead of four walls (16 contacts). -->
      <geom contype="1" conaffinity="28" condim="3" friction="0.8 0.01 0.001"
            solref="0.004 1" solimp="0.95 0.99 0.001"/>
    </default>
    <default class="brick">
      <!-- Brick parts touch other bricks (2), the gripper (4) and the world (16). Stiff
           contacts (4 ms time constant, solimp 0.95-0.99 over 1 mm) keep penetration far
           below the 1 mm stud clearance at 15-20 N press forces. -->
      <geom contype="18" conaffinity="6" condim="4" friction="1.0 0.01 0.001" density="600"
            solref="0.004 1" solimp="0.95 0.99 0.001"/>
      <default class="brick_wall">
        <!-- Cavity walls touch bricks and the gripper only; the base plate below carries the
             brick on the table. -->
        <geom contype="2" conaffinity="6"/>
      </default>
      <default class="brick_base">
        <!-- Invisible 1 mm plate under the walls: touches only the world, so it never
             blocks studs entering the cavity. -->
        <geom contype="16" conaffinity="0" condim="3" group="3" rgba="0 0 0 0" density="0"/>
      </default>
      <default class="brick_visual">
        <geom contype="0" conaffinity="0" density="0" group="2"/>
      </default>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.32 0.34 0.36" rgb2="0.27 0.29 0.31"
             width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="8 8" reflectance="0"/>
    <material name="table_leg" rgba="0.3 0.3 0.3 1"/>
    <material name="table" rgba="0.72 0.6 0.45 1"/>
    <material name="brick_red" rgba="0.85 0.08 0.08 1"/>
    <material name="brick_blue" rgba="0.08 0.2 0.85 1"/>
    <material name="skin" rgba="0.86 0.68 0.56 1"/>
    <material name="shirt" rgba="0.2 0.45 0.3 1"/>
    <!-- Grey-brown, not navy: blue is block B's colour for the tracker. -->
    <material name="trousers" rgba="0.30 0.27 0.24 1"/>
  </asset>

  <worldbody>
    <light name="key" pos="1.0 -1.0 3.0" dir="-0.2 0.3 -1" diffuse="0.55 0.55 0.55" castshadow="false"/>
    <light name="fill" pos="-1.0 1.5 2.5" dir="0.4 -0.4 -1" diffuse="0.3 0.3 0.3" castshadow="false"/>
    <geom name="floor" class="static" type="plane" size="6 6 0.1" material="floor"/>

    <!-- Table: top surface at z = 0.75 m world (0.18 m below the torso origin),
         x from 0.35 to 1.45 m, y from -0.6 to 0.6 m. -->
    <body name="table" pos="0.9 0 0.73">
      <geom name="table_top" class="static" type="box" size="0.55 0.6 0.02" material="table"/>
      <geom type="box" pos="0.5 0.55 -0.36" size="0.025 0.025 0.35" material="table_leg" contype="0" conaffinity="0"/>
      <geom type="box" pos="0.5 -0.55 -0.36" size="0.025 0.025 0.35" material="table_leg" contype="0" conaffinity="0"/>
      <geom type="box" pos="-0.5 0.55 -0.36" size="0.025 0.025 0.35" material="table_leg" contype="0" conaffinity="0"/>
      <geom type="box" pos="-0.5 -0.55 -0.36" size="0.025 0.025 0.35" material="table_leg" contype="0" conaffinity="0"/>
    </body>
    <!-- Puppet in a neutral standing pose (world frame; the teacher moves it). The person faces
         -x (towards the robot), so their left side is at world -y. -->
    <body name="puppet_head" mocap="true" pos="2.05 0 1.62">
      <geom type="sphere" class="puppet" size="0.1" material="skin"/>
    </body>
    <body name="puppet_neck" mocap="true" pos="2.05 0 1.5">
      <geom type="capsule" class="puppet" fromto="0 0 -0.04 0 0 0.04" size="0.04" material="skin"/>
    </body>
    <body name="puppet_torso" mocap="true" pos="2.05 0 1.2">
      <geom type="capsule" class="puppet" fromto="0 0 -0.21 0 0 0.21" size="0.14" material="shirt"/>
    </body>
    <body name="puppet_shoulder_left" mocap="true" pos="2.05 -0.19 1.42">
      <geom type="sphere" class="puppet" size="0.05" material="shirt"/>
    </body>
    <body name="puppet_shoulder_right" mocap="true" pos="2.05 0.19 1.42">
      <geom type="sphere" class="puppet" size="0.05" material="shirt"/>
    </body>
    <body name="puppet_upper_arm_left" mocap="true" pos="2.05 -0.2 1.28">
      <geom type="capsule" class="puppet" fromto="0 0 -0.12 0 0 0.12" size="0.04" material="shirt"/>
    </body>
    <body name="puppet_upper_arm_right" mocap="true" pos="2.05 0.2 1.28">
      <geom type="capsule" class="puppet" fromto="0 0 -0.12 0 0 0.12" size="0.04" material="shirt"/>
    </body>
    <body name="puppet_elbow_left" mocap="true" pos="2.05 -0.2 1.14">
      <geom type="sphere" class="puppet" size="0.04" material="skin"/>
    </body>
    <body name="puppet_elbow_right" mocap="true" pos="2.05 0.2 1.14">
      <geom type="sphere" class="puppet" size="0.04" material="skin"/>
    </body>
    <body name="puppet_forearm_left" mocap="true" pos="2.05 -0.2 1.01">
      <geom type="capsule" class="puppet" fromto="0 0 -0.11 0 0 0.11" size="0.033" material="skin"/>
    </body>
    <body name="puppet_forearm_right" mocap="true" pos="2.05 0.2 1.01">
      <geom type="capsule" class="puppet" fromto="0 0 -0.11 0 0 0.11" size="0.033" material="skin"/>
    </body>
    <body name="puppet_hand_left" mocap="true" pos="2.05 -0.2 0.88">
      <geom type="sphere" class="puppet" size="0.045" material="skin"/>
    </body>
    <body name="puppet_hand_right" mocap="true" pos="2.05 0.2 0.88">
      <geom type="sphere" class="puppet" size="0.045" material="skin"/>
    </body>
    <body name="puppet_legs" mocap="true" pos="2.05 0 0.47">
      <geom type="capsule" class="puppet" fromto="0 0 -0.39 0 0 0.39" size="0.12" material="trousers"/>
    </body>
    <!-- The teacher's bricks (same MEGA geometry as the assembly scene, no contacts): red
         block carried by the puppet's hand, blue target on the teacher's side of the table. -->
    <body name="teacher_block" mocap="true" pos="1.38 -0.15 0.7625">
      <geom name="teacher_block_slab" class="brick_visual" type="box" pos="0 0 0.0035" size="0.03 0.015 0.009" material="brick_red"/>
      <geom name="teacher_block_wall_xp" class="brick_visual" type="box" pos="0.029 0 -0.009" size="0.001 0.015 0.0035" material="brick_red"/>
      <geom name="teacher_block_wall_xn" class="brick_visual" type="box" pos="-0.029 0 -0.009" size="0.001 0.015 0.0035" material="brick_red"/>
      <geom name="teacher_block_wall_yp" class="brick_visual" type="box" pos="0 0.014 -0.009" size="0.028 0.001 0.0035" material="brick_red"/>
      <geom name="teacher_block_wall_yn" class="brick_visual" type="box" pos="0 -0.014 -0.009" size="0.028 0.001 0.0035" material="brick_red"/>
      <geom class="brick_visual" type="cylinder" pos="0.0225 0.0075 0.0155" size="0.0045 0.003" material="brick_red"/>
      <geom class="brick_visual" type="cylinder" pos="0.0225 -0.0075 0.0155" size="0.0045 0.003" material="brick_red"/>
      <geom class="brick_visual" type="cylinder" pos="0.0075 0.0075 0.0155" size="0.0045 0.003" material="brick_red"/>
      <geom class="brick_visual" type="cylinder" pos="0.0075 -0.0075 0.0155" size="0.0045 0.003" material="brick_red"/>
      <geom class="brick_visual" type="cylinder" pos="-0.0075 0.0075 0.0155" size="0.0045 0.003" material="brick_red"/>
      <geom class="brick_visual" type="cylinder" pos="-0.0075 -0.0075 0.0155" size="0.0045 0.003" material="brick_red"/>
      <geom class="brick_visual" type="cylinder" pos="-0.0225 0.0075 0.0155" size="0.0045 0.003" material="brick_red"/>
      <geom class="brick_visual" type="cylinder" pos="-0.0225 -0.0075 0.0155" size="0.0045 0.003" material="brick_red"/>
    </body>
    <body name="teacher_target" mocap="true" pos="1.38 0.15 0.7625">
      <geom name="teacher_target_slab" class="brick_visual" type="box" pos="0 0 0.0035" size="0.03 0.015 0.009" material="brick_blue"/>
      <geom name="teacher_target_wall_xp" class="brick_visual" type="box" pos="0.029 0 -0.009" size="0.001 0.015 0.0035" material="brick_blue"/>
      <geom name="teacher_target_wall_xn" class="brick_visual" type="box" pos="-0.029 0 -0.009" size="0.001 0.015 0.0035" material="brick_blue"/>
      <geom name="teacher_target_wall_yp" class="brick_visual" type="box" pos="0 0.014 -0.009" size="0.028 0.001 0.0035" material="brick_blue"/>
      <geom name="teacher_target_wall_yn" class="brick_visual" type="box" pos="0 -0.014 -0.009" size="0.028 0.001 0.0035" material="brick_blue"/>
      <geom class="brick_visual" type="cylinder" pos="0.0225 0.0075 0.0155" size="0.0045 0.003" material="brick_blue"/>
      <geom class="brick_visual" type="cylinder" pos="0.0225 -0.0075 0.0155" size="0.0045 0.003" material="brick_blue"/>
      <geom class="brick_visual" type="cylinder" pos="0.0075 0.0075 0.0155" size="0.0045 0.003" material="brick_blue"/>
      <geom class="brick_visual" type="cylinder" pos="0.0075 -0.0075 0.0155" size="0.0045 0.003" material="brick_blue"/>
      <geom class="brick_visual" type="cylinder" pos="-0.0075 0.0075 0.0155" size="0.0045 0.003" material="brick_blue"/>
      <geom class="brick_visual" type="cylinder" pos="-0.0075 -0.0075 0.0155" size="0.0045 0.003" material="brick_blue"/>
      <geom class="brick_visual" type="cylinder" pos="-0.0225 0.0075 0.0155" size="0.0045 0.003" material="brick_blue"/>
      <geom class="brick_visual" type="cylinder" pos="-0.0225 -0.0075 0.0155" size="0.0045 0.003" material="brick_blue"/>
    </body>

    <camera name="overview" pos="1.0 -2.6 1.9" xyaxes="1 0 0 0 0.42 0.91" fovy="50"/>
  </worldbody>
</mujoco>
