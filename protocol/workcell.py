"""Facts of the workcell the executor, the learner's teach-time check and the teach scene all
rely on: the table top in the robot's base frame (the MJCF's ``table_top`` box in
sim_bridge/models/workcell.xml) and where the gripper's fingertips sit in the hand frame
(baxter.xml's gripper: the pads' tips); and the obstacle scenes' wall, as perception labels
it and as its size is known to the executor's world model (sim_bridge/models/obstacle.xml's
box; tests/unit/test_obstacle_sim.py checks the two agree)."""

from __future__ import annotations

TABLE_Z = -0.18  # table top, base frame (m)
TABLE_X = (0.35, 1.45)  # its x extent, base frame (m)
TABLE_Y = (-0.6, 0.6)  # its y extent, base frame (m)
FINGERTIP_Z = 0.068  # the pads' tips along the hand z axis from the hand frame (m)
OBSTACLE = "obstacle"  # the wall's body name and its detection label
OBSTACLE_SIZE = (0.16, 0.03, 0.14)  # the wall: long x thick x tall (m)
