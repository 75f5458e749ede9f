<!-- Obstacle teaching scene: the teaching scene (robot, table, the person and their blocks)
     with the person's wall (obstacle.xml's box, grey) between their block and their target,
     which they carry the block over. No wall on the robot's side (no blocks there either;
     see sim_bridge/teach_scene.py ObstacleTeach). Positions: teach_scene.py OBSTACLE_TEACH.
     The person's shirt is grey here: green is the obstacle's colour for the tracker. -->
<mujoco model="baxter_obstacle_teach">
  <include file="baxter.xml"/>
  <include file="workcell.xml"/>
  <include file="obstacle.xml"/>

  <asset>
    <material name="shirt" rgba="0.5 0.47 0.45 1"/>
    <material name="teacher_wall" rgba="0.62 0.62 0.64 1"/>
  </asset>
  <include file="person.xml"/>

  <worldbody>
    <body name="teacher_obstacle" mocap="true" pos="1.39 0.09 0.82">
      <geom name="teacher_obstacle" class="obstacle" material="teacher_wall"/>
    </body>
    <camera name="overview" pos="1.0 -2.6 1.9" xyaxes="1 0 0 0 0.42 0.91" fovy="50"/>
  </worldbody>
</mujoco>
