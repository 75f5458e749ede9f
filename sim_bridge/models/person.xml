<!-- The person's side of the teaching table: a person-sized puppet of mocap capsules
     standing across the table ~2 m from the head camera, facing the robot, and the person's
     own red block (mocap, carried by their hand) and blue target block. Puppet parts never
     collide. The shirt's material is the including scene's (a green shirt would be an
     obstacle to the colour tracker where one is looked for). Needs workcell.xml. -->
<mujoco model="person">
  <default>
    <default class="puppet">
      <geom contype="0" conaffinity="0" density="0" group="1"/>
    </default>
  </default>

  <asset>
    <material name="skin" rgba="0.86 0.68 0.56 1"/>
    <!-- Grey-brown, not navy: blue is block B's colour for the tracker. -->
    <material name="trousers" rgba="0.30 0.27 0.24 1"/>
  </asset>

  <worldbody>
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
  </worldbody>
</mujoco>
