<!-- Obstacle teaching scene: the teaching scene (robot, table, the person and their blocks)
     with the person's wall (obstacle.xml's box, in its green) between their block and their
     target, which they carry the block over. The wall is green so that perception locates it
     as "obstacle" while the person teaches, as in the obstacle scene: the sequencer measures
     how far the carried block stays above it (statemachine/clearance.py). No wall on the
     robot's side (no blocks there either; see sim_bridge/teach_scene.py ObstacleTeach).
     Positions: teach_scene.py OBSTACLE_TEACH. The person's shirt is grey here: green is the
     obstacle's colour for the tracker, and only the wall may be green. -->
<mujoco model="baxter_obstacle_teach">
  <include file="baxter.xml"/>
  <include file="workcell.xml"/>
  <include file="obstacle.xml"/>

  <asset>
    <material name="shirt" rgba="0.5 0.47 0.45 1"/>
  </asset>
  <include file="person.xml"/>

  <worldbody>
    <body name="teacher_obstacle" mocap="true" pos="1.39 0.09 0.82">
      <geom name="teacher_obstacle" class="obstacle"/>
    </body>
    <camera name="overview" pos="1.0 -2.6 1.9" xyaxes="1 0 0 0 0.42 0.91" fovy="50"/>
  </worldbody>
</mujoco>
