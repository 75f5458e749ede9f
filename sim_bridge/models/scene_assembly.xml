<!-- Assembly scene: Baxter at a table with two MEGA-scale bricks, red block A and blue
     block B. A's hollow underside receives B's studs with 1 mm clearance per side: an
     aligned press seats A flush on B (A's centre 25 mm above B's); a press 5 mm off lands
     A's walls on B's stud tops and A stays about 6 mm high. See README.md. -->
<mujoco model="baxter_assembly">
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
    <!-- MEGA-scale brick, body frame at the centre of the 60 x 30 x 25 mm body (studs
         excluded): top slab 18 mm; four 2 mm walls, 7 mm deep, around the cavity (inner
         56 x 26 mm); 2x4 studs r 4.5 mm, 6 mm high, pitch 15 mm (outer extent 54 x 24 mm),
         so studs enter a cavity with 1 mm clearance per side. -->
    <body name="block_a" pos="0.68 -0.18 0.7625" quat="1 0 0 0">
      <freejoint name="block_a"/>
      <geom name="block_a_slab" class="brick" type="box" pos="0 0 0.0035" size="0.03 0.015 0.009" material="brick_red"/>
      <geom name="block_a_wall_xp" class="brick_wall" type="box" pos="0.029 0 -0.009" size="0.001 0.015 0.0035" material="brick_red"/>
      <geom name="block_a_wall_xn" class="brick_wall" type="box" pos="-0.029 0 -0.009" size="0.001 0.015 0.0035" material="brick_red"/>
      <geom name="block_a_wall_yp" class="brick_wall" type="box" pos="0 0.014 -0.009" size="0.028 0.001 0.0035" material="brick_red"/>
      <geom name="block_a_wall_yn" class="brick_wall" type="box" pos="0 -0.014 -0.009" size="0.028 0.001 0.0035" material="brick_red"/>
      <geom name="block_a_base" class="brick_base" type="box" pos="0 0 -0.012" size="0.03 0.015 0.0005"/>
      <geom class="brick" type="cylinder" pos="0.0225 0.0075 0.0155" size="0.0045 0.003" material="brick_red"/>
      <geom class="brick" type="cylinder" pos="0.0225 -0.0075 0.0155" size="0.0045 0.003" material="brick_red"/>
      <geom class="brick" type="cylinder" pos="0.0075 0.0075 0.0155" size="0.0045 0.003" material="brick_red"/>
      <geom class="brick" type="cylinder" pos="0.0075 -0.0075 0.0155" size="0.0045 0.003" material="brick_red"/>
      <geom class="brick" type="cylinder" pos="-0.0075 0.0075 0.0155" size="0.0045 0.003" material="brick_red"/>
      <geom class="brick" type="cylinder" pos="-0.0075 -0.0075 0.0155" size="0.0045 0.003" material="brick_red"/>
      <geom class="brick" type="cylinder" pos="-0.0225 0.0075 0.0155" size="0.0045 0.003" material="brick_red"/>
      <geom class="brick" type="cylinder" pos="-0.0225 -0.0075 0.0155" size="0.0045 0.003" material="brick_red"/>
    </body>
    <body name="block_b" pos="0.68 -0.38 0.7625" quat="1 0 0 0">
      <freejoint name="block_b"/>
      <geom name="block_b_slab" class="brick" type="box" pos="0 0 0.0035" size="0.03 0.015 0.009" material="brick_blue"/>
      <geom name="block_b_wall_xp" class="brick_wall" type="box" pos="0.029 0 -0.009" size="0.001 0.015 0.0035" material="brick_blue"/>
      <geom name="block_b_wall_xn" class="brick_wall" type="box" pos="-0.029 0 -0.009" size="0.001 0.015 0.0035" material="brick_blue"/>
      <geom name="block_b_wall_yp" class="brick_wall" type="box" pos="0 0.014 -0.009" size="0.028 0.001 0.0035" material="brick_blue"/>
      <geom name="block_b_wall_yn" class="brick_wall" type="box" pos="0 -0.014 -0.009" size="0.028 0.001 0.0035" material="brick_blue"/>
      <geom name="block_b_base" class="brick_base" type="box" pos="0 0 -0.012" size="0.03 0.015 0.0005"/>
      <geom class="brick" type="cylinder" pos="0.0225 0.0075 0.0155" size="0.0045 0.003" material="brick_blue"/>
      <geom class="brick" type="cylinder" pos="0.0225 -0.0075 0.0155" size="0.0045 0.003" material="brick_blue"/>
      <geom class="brick" type="cylinder" pos="0.0075 0.0075 0.0155" size="0.0045 0.003" material="brick_blue"/>
      <geom class="brick" type="cylinder" pos="0.0075 -0.0075 0.0155" size="0.0045 0.003" material="brick_blue"/>
      <geom class="brick" type="cylinder" pos="-0.0075 0.0075 0.0155" size="0.0045 0.003" material="brick_blue"/>
      <geom class="brick" type="cylinder" pos="-0.0075 -0.0075 0.0155" size="0.0045 0.003" material="brick_blue"/>
      <geom class="brick" type="cylinder" pos="-0.0225 0.0075 0.0155" size="0.0045 0.003" material="brick_blue"/>
      <geom class="brick" type="cylinder" pos="-0.0225 -0.0075 0.0155" size="0.0045 0.003" material="brick_blue"/>
    </body>

    <camera name="overview" pos="2.1 -1.6 1.75" xyaxes="0.6 0.8 0 -0.33 0.25 0.91" fovy="50"/>
  </worldbody>
</mujoco>
