<!-- The workcell every table scene shares: physics options, rendering, the contact classes
     of the static world and the bricks, their materials, the lights, the floor and the table.
     Scenes include it after baxter.xml (see README.md). -->
<mujoco model="workcell">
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
  </worldbody>
</mujoco>
