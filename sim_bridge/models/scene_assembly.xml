<!-- Assembly scene: Baxter at a table with two MEGA-scale bricks, red block A and blue
     block B. A's hollow underside receives B's studs with 1 mm clearance per side: an
     aligned press seats A flush on B (A's centre 25 mm above B's); a press 5 mm off lands
     A's walls on B's stud tops and A stays about 6 mm high. See README.md. -->
<mujoco model="baxter_assembly">
  <include file="baxter.xml"/>
  <include file="workcell.xml"/>
  <include file="bricks.xml"/>

  <worldbody>
    <camera name="overview" pos="2.1 -1.6 1.75" xyaxes="0.6 0.8 0 -0.33 0.25 0.91" fovy="50"/>
  </worldbody>
</mujoco>
