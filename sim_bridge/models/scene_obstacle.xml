<!-- Obstacle scene: the assembly scene (blocks A and B) with a green wall standing on the
     table between them (obstacle.xml), 14 cm tall, so that a straight or minimum-jerk joint
     carry from A to B hits it. Simulator.reset's layouts put it between A and B, across
     the A-B line (sim_bridge/scene.py). See README.md. -->
<mujoco model="baxter_obstacle">
  <include file="baxter.xml"/>
  <include file="workcell.xml"/>
  <include file="bricks.xml"/>
  <include file="obstacle.xml"/>

  <worldbody>
    <!-- Between the bricks' places in bricks.xml, its long side across the A-B line. -->
    <body name="obstacle" mocap="true" pos="0.68 -0.28 0.82">
      <geom name="obstacle" class="obstacle"/>
    </body>
    <camera name="overview" pos="2.1 -1.6 1.75" xyaxes="0.6 0.8 0 -0.33 0.25 0.91" fovy="50"/>
  </worldbody>
</mujoco>
