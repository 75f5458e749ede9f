<!-- Teaching scene: the robot and table as the head camera (Kinect stand-in) sees them,
     with a person-sized puppet of mocap capsules standing across the table ~2 m from the
     camera, facing the robot, and the teacher's own red block (mocap, carried by the
     teacher's hand) and blue target block. Puppet parts never collide; the teacher
     poses them with Simulator.set_mocap / pose_puppet (base-frame coordinates). -->
<mujoco model="baxter_teach">
  <include file="baxter.xml"/>
  <include file="workcell.xml"/>

  <asset>
    <material name="shirt" rgba="0.2 0.45 0.3 1"/>
  </asset>
  <include file="person.xml"/>

  <worldbody>
    <camera name="overview" pos="1.0 -2.6 1.9" xyaxes="1 0 0 0 0.42 0.91" fovy="50"/>
  </worldbody>
</mujoco>
