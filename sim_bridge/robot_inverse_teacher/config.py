"""How the teacher behaves: every knob of the teacher (:class:`TeacherConfig`) and its
phases. The task and the facts of ``scene_teach.xml`` are in :mod:`sim_bridge.teach_scene`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from services.mapper.skeleton_map import MapperConfig
from sim_bridge.kinect_noise import DROP_RATE
from sim_bridge.teach_scene import (
    FLOOR_Z,
    HEAD_CAMERA_ORIENTATION,
    HEAD_CAMERA_POSITION,
    TABLE_Z,
    TEACHER_TARGET,
)

Phase = Literal["idle", "settle", "approach", "descend", "grasp", "carry", "hold", "release",
                "withdraw", "rest"]
GRASPING_PHASES = ("grasp", "carry", "hold")
# The hand stays put on the block here (on the table, on the target): no corrections.
FROZEN_PHASES = ("grasp", "hold", "release")


@dataclass(frozen=True)
class TeacherConfig:
    """How the teacher moves, looks to a Kinect and reacts to the robot."""

    seed: int = 0  # every random choice (variability, noise, drops) follows from it
    rate_hz: float = 30.0  # Kinect frame rate
    noise: bool = True  # False: exact skeletons, no inferred joints, no drops, no jitter
    noise_scale: float = 1.0  # multiplies the measured noise levels
    drop_rate: float = DROP_RATE  # fraction of frames dropped (never two in a row)
    lost_rate: float = 0.0  # fraction of frames a hand is lost (state 0, NaN); 0 on the real data
    closed_loop: bool = True  # correct the arm from the robot's measured hand
    ki: float = 1.0  # integral gain (1/s) of the offset correction (joint space, via J+)
    error_filter_s: float = 0.4  # the person reacts to the hand error low-passed this much
    offset_settle_s: float = 0.5  # plan still this long: the remaining error is an offset
    lead_gain: float = 0.8  # moves ahead of the plan by this fraction of the robot's lag
    max_lead_s: float = 0.3  # ... at most this far ahead
    lead_rate: float = 0.1  # s of lead gained or lost per s (keeps the person's time monotone)
    max_correction: float = 0.08  # rad per joint: bound on the correction
    max_feedback_error: float = 0.10  # m: larger errors mean "not following", ignored
    integral_leak_s: float = 20.0  # the offset correction fades with this time constant
    lead_in_s: float = 4.0  # before the first demonstration: from start_posture to rest
    start_posture: tuple[float, float, float, float] = (0.0, -0.55, 0.0, 0.75)  # S0-E1 the
    #   robot starts in (the simulator's home); the lead-in holds it, then moves to rest
    lead_in_hold_s: float = 1.0  # hold start_posture this long (the executor turns the wrist)
    lead_in_move_s: float = 2.5  # then move to rest over a lifted path in this time
    pause_s: float = 2.0  # rest between demonstrations
    speed_range: tuple[float, float] = (0.85, 1.2)  # speed factor per demonstration
    arc_height_range: tuple[float, float] = (0.08, 0.16)  # m, carry arc apex (robot side)
    bow_max: float = 0.03  # m, lateral bow of the carry arc
    hover_range: tuple[float, float] = (0.15, 0.19)  # m, approach point above the grasp: high
    #   enough that the hand meets the block during the descent, not while it slows to hover
    offset_sigma: float = 0.004  # m, grasp/place point offsets (x, y), clipped at 2 sigma
    duration_jitter: float = 0.15  # +- fraction on each phase duration
    grasp_height: float = 0.15  # m, robot hand frame above A's centre when "grasping"; with
    #   the mapper's fixed W1 the fingers then clear the table by ~8 cm (scene_teach has no
    #   block there, and Kinect noise makes the followed hand dip by up to 5 cm)
    stack_height: float = 0.025  # m, A's centre above B's when set on it
    setdown_speed: float = 0.2  # m/s, the person's block touches down at this speed
    contact_distance: float = 0.10  # m, hand-block distance that counts as "at the block" (the
    #   truth of the segmenter's start; use the same value as its grasp_distance_m)
    rest_clearance: float = 0.17  # m, the hand at rest stays this far from both blocks (more
    #   than the segmenter's release distance, 0.15, so it re-arms between demonstrations)
    rest_offset: tuple[float, float, float] = (-0.05, 0.0, 0.25)  # rest: from mid(A, B), m
    person_height: float = 1.75  # m; body segments scale with it
    knee_bend: float = 0.08  # m the hips drop (bent knees) while bowing over the table
    facing_yaw: float = math.pi  # rad, the person's forward direction in the base xy plane
    block_offset: tuple[float, float, float] = (0.01, 0.035, -0.025)  # m, held block from the
    #   hand joint: forward, inward (towards the midline), up, in the person's horizontal frame;
    #   beside the fist rather than under it, so the head camera sees the block past the hand
    teacher_target: tuple[float, float, float] = TEACHER_TARGET  # blue block centre, base
    table_z: float = TABLE_Z  # teacher-side table top, base frame
    floor_z: float = FLOOR_Z  # floor, base frame
    camera_position: tuple[float, float, float] = HEAD_CAMERA_POSITION  # optical frame, base
    camera_orientation: tuple[float, float, float, float] = HEAD_CAMERA_ORIENTATION  # w,x,y,z
    mapper: MapperConfig = field(default_factory=MapperConfig)  # the mapping to invert

    def __post_init__(self) -> None:
        positive = ("rate_hz", "max_correction", "max_feedback_error", "error_filter_s",
                    "grasp_height", "setdown_speed", "contact_distance", "person_height")
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v!r}")
        if not self.integral_leak_s > 0:
            raise ValueError("integral_leak_s must be positive")
        if not (0.0 <= self.lead_rate < 1.0 and 0.0 <= self.max_lead_s <= 1.0):
            raise ValueError("lead_rate must be in [0, 1) and max_lead_s in [0, 1] s")
        for name in ("noise_scale", "ki", "offset_settle_s", "lead_gain", "lead_in_s", "pause_s", "bow_max",
                     "offset_sigma", "duration_jitter", "stack_height", "knee_bend"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0, got {v!r}")
        for name in ("drop_rate", "lost_rate"):
            if not 0.0 <= getattr(self, name) < 0.5:
                raise ValueError(f"{name} must be in [0, 0.5)")
        for name in ("speed_range", "arc_height_range", "hover_range"):
            lo, hi = getattr(self, name)
            if not 0.0 < lo <= hi:
                raise ValueError(f"{name} must be (lo, hi) with 0 < lo <= hi")
        if self.lead_in_s < self.lead_in_hold_s + self.lead_in_move_s:
            raise ValueError("lead_in_s must cover lead_in_hold_s + lead_in_move_s")
        if self.duration_jitter >= 0.5:
            raise ValueError("duration_jitter must be < 0.5")
        if not 1.2 <= self.person_height <= 2.2:
            raise ValueError("person_height must be a human height, 1.2-2.2 m")

