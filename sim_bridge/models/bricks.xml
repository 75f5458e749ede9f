<!-- Block A (red) and block B (blue), the assembly's MEGA-scale bricks on free joints; A's
     hollow underside receives B's studs with 1 mm clearance per side. Needs workcell.xml's
     brick classes and materials. -->
<mujoco model="bricks">
  <worldbody>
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
  </worldbody>
</mujoco>
