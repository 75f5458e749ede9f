<!-- The obstacle of the obstacle scenes: a green box 0.16 m long, 0.03 m thick and 0.14 m
     tall (class "obstacle", the body frame at its centre, the long side along its x). It is
     a mocap body: kinematic, so nothing pushes or tips it, and Simulator.reset's layouts
     move it like the bricks. The including scene places the body (name "obstacle") with
     its centre 0.07 m above the table top. Needs workcell.xml. -->
<mujoco model="obstacle">
  <default>
    <default class="obstacle">
      <!-- Touches what the static world touches (bit 1 with 4, 8, 16): the gripper, the arm
           links and the brick parts that may touch the world, so a carry that hits it is
           stopped by it; as a mocap body it is not tested against the table or floor. -->
      <geom type="box" size="0.08 0.015 0.07" contype="1" conaffinity="28" condim="3"
            friction="0.8 0.01 0.001" solref="0.004 1" solimp="0.95 0.99 0.001"
            material="obstacle"/>
    </default>
  </default>

  <asset>
    <!-- Hue ~131 deg (OpenCV 65), the middle of perception's "green" preset (40-85). -->
    <material name="obstacle" rgba="0.1 0.65 0.2 1"/>
  </asset>
</mujoco>
