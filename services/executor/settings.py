"""The executor actions' settings: one dataclass, each field's comment its help text
(``lfd run executor --help``); the node's config (``node.ExecutorConfig``) extends it.

Geometry: base frame, metres. The tool point (TCP, between the finger pads) sits
``tcp_offset`` along the hand z axis, i.e. straight below the hand frame when the gripper
points down. Blocks are located by their centres; a block standing on the table has its
centre ``block_height / 2`` above ``table_z``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from protocol.baxter import ARMS
from protocol.workcell import OBSTACLE, OBSTACLE_SIZE
from services.executor.press import PressSettings
from services.executor.safety import SafetyLimits, TableGuard


@dataclass
class ActionSettings:
    """Everything the actions need to know; ExecutorConfig extends this. The press has its own
    section (``insert``: :class:`PressSettings`), defined once in the pure core."""

    arm: str = "right"  # the arm this executor drives (the only one it writes to)
    command_rate_hz: float = 50.0  # joint commands per second of robot time while moving
    speed_scale: float = 0.5  # safety: fraction of Baxter's joint speed limits allowed
    max_step: float = 0.25  # safety: largest command distance (rad) from the measured joints
    deadman_s: float = 0.2  # safety: a target older than this (s) is stale: hold
    follow_engage_rad: float = 0.15  # follow: a target this far (rad, any of S0-E1) from the arm is caught up with slowly
    follow_catch_up_fraction: float = 0.25  # follow: fraction of the speed limit used until the arm has caught up
    follow_keepalive_s: float = 0.04  # follow: a target reached unchanged is repeated once this long (s) passed without a fresh one (so within it plus a joint-state period), not every tick (0: every tick)
    state_timeout_s: float = 1.0  # wall s without a joint state during motion: fault, hold
    table_z: float = TableGuard.z  # table surface height in the base frame (m)
    table_x: list[float] = field(default_factory=lambda: list(TableGuard.x_range))  # table top's x extent in the base frame (m)
    table_y: list[float] = field(default_factory=lambda: list(TableGuard.y_range))  # table top's y extent in the base frame (m)
    follow_near_table_fraction: float = 0.5  # follow: fraction of the speed limit while the last command was within 15 cm of the table keep-out (the arm lags less, and touches softer)
    follow_table_clearance: float = 0.05  # follow: the gripper and wrist keep this far from the table top, above and beside it (m); < 0 turns the guard off
    block_height: float = 0.025  # brick body height without studs (m)
    block_length: float = 0.06  # brick length along its detected yaw (m): the world model's block boxes
    block_width: float = 0.03  # brick width across its yaw (m)
    stud_height: float = 0.006  # stud height on top of a brick (m)
    tcp_offset: float = 0.055  # tool point along the hand z axis (m)
    trust_table_height: bool = True  # block z from the table height (depth is noisier)
    approach_height: float = 0.38  # TCP height above the table to approach from (thesis 38 cm)
    grasp_offset_z: float = 0.0055  # TCP above the block centre when grasping (palm over studs)
    line_speed: float = 0.15  # peak TCP speed (m/s) of straight moves in free space
    descend_speed: float = 0.12  # peak TCP speed (m/s) of the descent onto the block
    fine_speed: float = 0.03  # peak TCP speed (m/s) of short moves near B (align)
    joint_speed_fraction: float = 0.8  # planned joint speed / safety speed limit (< 1: margin)
    min_move_s: float = 0.6  # shortest joint-space move (s)
    settle_tolerance: float = 0.001  # rad: a move has arrived when every joint is this close
    settle_timeout_s: float = 2.0  # s after a move's end to arrive, else "did not reach"
    gripper_force_n: float = 20.0  # grip force sent with close commands (N)
    grasp_close_s: float = 0.4  # s over which the fingers close (a ramp of the opening)
    grasp_settle_s: float = 0.3  # s to wait after closing before checking the fingers
    grasp_min_opening: float = 0.012  # m pad gap: below this after closing = closed on nothing (8 mm)
    grasp_max_opening: float = 0.07  # m pad gap: above this after closing = fingers did not close
    release_settle_s: float = 0.5  # s to wait after opening
    lift_height: float = 0.10  # m the TCP rises after the grasp
    place_clearance: float = 0.02  # m between A's underside and B's stud tops after transport
    pre_insert_gap: float = 0.003  # m between A's underside and B's stud tops before pressing
    align_max_correction: float = 0.03  # m: a larger perceived A-B offset is refused
    align_tolerance: float = 0.0005  # m: residual A-B offset that needs no further correction
    align_iterations: int = 2  # perceive-correct rounds at most
    insert: PressSettings = field(default_factory=PressSettings)  # the guarded press and the search (press.py PressSettings)
    collision_force_n: float = 40.0  # N: a wrist force this large in any direction stops any action
    press_axis_sign: float = 1.0  # sign of the base-frame force z when pressing down (+z here)
    retreat_height: float = 0.10  # m the TCP rises after the release
    detection_max_age_s: float = 1.0  # detections older than this (robot time) are not used
    detection_z_tolerance: float = 0.02  # m: a block on the table is this close to its height
    align_fresh_b: bool = False  # align on B's latest detection (partly hidden by A by then)
    align_wait_s: float = 0.5  # s to wait for a detection of A in the hand before estimating
    align_detection_gate: float = 0.005  # m: a held-A detection further from the grasp estimate is something else
    locate_wait_s: float = 3.0  # s to wait for both blocks in view
    locate_average_s: float = 1.0  # s of detections averaged for each block (per-frame noise ~0.5 mm, ~1 deg); 0: the newest only
    hold_dwell_s: float = 0.5  # s a "hold" goal holds before reporting (params duration_s)
    home: list[float] = field(default_factory=list)  # home joints (7); empty = neutral down
    # Transport's learned skill and the range it covers (services/executor/skill_plan.py).
    transport: str = "learned"  # learned: the learned skill (falling back as transport() says); min_jerk: the baseline of `lfd eval --transport min-jerk`, a min-jerk joint move whatever was learned, its world check reported in the result but NOT enforced (to measure what a carry without the demonstration would hit; never for a real cell)
    skill_kind: str = "joint"  # transport's learned skill: joint (the learned S0-E1, retargeted) or tp (the learner's task-parameterised hand path for this layout, asked for on learner/reproduce/{skill}; the joint skill when that fails, said in the result)
    skill_query_timeout_s: float = 2.0  # tp: wall s to wait for the learner's reproduction
    range_margin_m: float = 0.05  # a layout whose grasp-place distance or height change is this far (m) outside the demonstrated spread is out of range
    range_margin_deg: float = 20.0  # ... or whose direction is this far (deg) outside the demonstrated spread
    out_of_range: str = "proceed"  # a layout out of the demonstrated range: proceed (said in the result) or refuse (transport fails before moving)
    plan_margin: float = 0.01  # m every planned path (transport, approach, lines, joint moves) keeps between the gripper, held block, wrist and forearm and the table, blocks and obstacles before its first command; closer is refused (world.py)
    plan_contact_zone: float = 0.05  # m of tool-point travel from a path's start (end) within which an object it starts (ends) touching is not checked until the path is clear of it (from when it last was): the descent onto A, the lift off the table, the align and press onto B, the retreat (world.py)
    plan_contact_depth: float = 0.01  # m a path may reach into an object it starts or ends touching (a brick part way onto B's studs, detection noise); deeper is refused
    obstacle_sizes: dict[str, list[float]] = field(default_factory=lambda: {OBSTACLE: list(OBSTACLE_SIZE)})  # detection label -> [length along its yaw, width, height] (m) of a box standing on the table that planned paths keep clear of
    keep_demo_clearance: bool = True  # a learned carry that passes over an obstacle lower than the demonstrations did (the trajectory's demo_clearance_m) is raised there to that clearance, re-checked, and run raised (said in the result); False: run as learned
    max_clearance_raise_m: float = 0.08  # m: the most keep_demo_clearance may raise a learned carry (a larger shortfall is raised this much, said in the result)
    over_top_clearance: float = 0.05  # m transport's last resort (learned and min-jerk refused) lifts the lowest point of the gripper or held block above the highest block or obstacle before crossing

    def __post_init__(self) -> None:
        if self.arm not in ARMS:
            raise ValueError(f"arm must be one of {ARMS}, got {self.arm!r}")
        if not 20.0 <= self.command_rate_hz <= 200.0:
            raise ValueError("command_rate_hz must be in [20, 200] (the robot needs >= 20 Hz)")
        if not 0.0 <= self.follow_keepalive_s <= 0.04:
            raise ValueError("follow_keepalive_s must be in [0, 0.04] s (with 100 Hz joint states "
                             "the robot then hears at least every 50 ms: it needs >= 20 Hz)")
        positive = (
            "max_step", "deadman_s", "state_timeout_s", "block_height", "block_length",
            "block_width", "tcp_offset",
            "approach_height", "line_speed", "descend_speed", "fine_speed", "min_move_s",
            "settle_tolerance", "settle_timeout_s", "gripper_force_n", "grasp_close_s",
            "grasp_settle_s", "lift_height", "place_clearance", "pre_insert_gap",
            "align_max_correction", "align_tolerance", "collision_force_n",
            "retreat_height", "detection_max_age_s", "detection_z_tolerance", "align_wait_s",
            "align_detection_gate", "follow_engage_rad",
            "locate_wait_s", "hold_dwell_s")
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v}")
        for name in ("stud_height", "grasp_offset_z", "release_settle_s"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be a finite number >= 0")
        if not 0 < self.speed_scale <= 1 or not 0 < self.joint_speed_fraction <= 1:
            raise ValueError("speed_scale and joint_speed_fraction must be in (0, 1]")
        if not 0 < self.follow_catch_up_fraction <= 1:
            raise ValueError("follow_catch_up_fraction must be in (0, 1]")
        if not 0 < self.follow_near_table_fraction <= 1:
            raise ValueError("follow_near_table_fraction must be in (0, 1]")
        if not math.isfinite(self.table_z):
            raise ValueError("table_z must be finite")
        for name in ("table_x", "table_y"):
            v = getattr(self, name)
            if len(v) != 2 or not all(math.isfinite(x) for x in v) or not v[0] < v[1]:
                raise ValueError(f"{name} must be [low, high] with low < high, got {v!r}")
        if not math.isfinite(self.follow_table_clearance):
            raise ValueError("follow_table_clearance must be finite (< 0 turns the guard off)")
        if not 0 <= self.grasp_min_opening < self.grasp_max_opening:
            raise ValueError("need 0 <= grasp_min_opening < grasp_max_opening")
        if not isinstance(self.insert, PressSettings):
            raise ValueError(f"insert must be PressSettings, got {type(self.insert).__name__}")
        if self.press_axis_sign not in (1.0, -1.0):
            raise ValueError("press_axis_sign must be 1 or -1")
        if not (math.isfinite(self.locate_average_s) and self.locate_average_s >= 0):
            raise ValueError("locate_average_s must be a finite number >= 0")
        if self.align_iterations < 1:
            raise ValueError("align_iterations must be >= 1")
        if self.approach_height <= self.block_height + self.stud_height:
            raise ValueError("approach_height must clear a block")
        for name in ("plan_margin", "plan_contact_zone", "plan_contact_depth"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be a finite number >= 0 (m)")
        if not (math.isfinite(self.over_top_clearance)
                and self.over_top_clearance > self.plan_margin):
            raise ValueError("over_top_clearance must be finite and > plan_margin (m)")
        if not isinstance(self.keep_demo_clearance, bool):
            raise ValueError(f"keep_demo_clearance must be true or false, got "
                             f"{self.keep_demo_clearance!r}")
        if not (math.isfinite(self.max_clearance_raise_m) and self.max_clearance_raise_m > 0):
            raise ValueError(f"max_clearance_raise_m must be a finite number > 0 (m), got "
                             f"{self.max_clearance_raise_m!r}")
        for label, size in self.obstacle_sizes.items():
            if len(size) != 3 or not all(math.isfinite(v) and v > 0 for v in size):
                raise ValueError(f"obstacle_sizes[{label!r}] must be [length, width, height], "
                                 f"three finite numbers > 0 (m), got {size!r}")
        if self.transport not in ("learned", "min_jerk"):
            raise ValueError(f"transport must be learned or min_jerk, got {self.transport!r}")
        if self.skill_kind not in ("joint", "tp"):
            raise ValueError(f"skill_kind must be joint or tp, got {self.skill_kind!r}")
        if self.out_of_range not in ("proceed", "refuse"):
            raise ValueError(f"out_of_range must be proceed or refuse, got {self.out_of_range!r}")
        if not (math.isfinite(self.skill_query_timeout_s) and self.skill_query_timeout_s > 0):
            raise ValueError("skill_query_timeout_s must be a finite number > 0 (s)")
        for name in ("range_margin_m", "range_margin_deg"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be a finite number >= 0")
        if self.home and (len(self.home) != 7 or not all(math.isfinite(v) for v in self.home)):
            raise ValueError("home must be empty or 7 finite joint angles")

    def safety_limits(self) -> SafetyLimits:
        return SafetyLimits.for_arm(self.arm, speed_scale=self.speed_scale,
                                    max_step=self.max_step, deadman_timeout=self.deadman_s,
                                    nominal_dt=1.0 / self.command_rate_hz)

    def table_guard(self) -> TableGuard | None:
        """The table the follower keeps the gripper above, or None when turned off."""
        if self.follow_table_clearance < 0:
            return None
        return TableGuard(tuple(self.table_x), tuple(self.table_y), self.table_z,
                          self.follow_table_clearance)

    @property
    def block_on_table_z(self) -> float:
        """Centre height of a block standing on the table."""
        return self.table_z + self.block_height / 2


__all__ = ["ActionSettings", "PressSettings"]
