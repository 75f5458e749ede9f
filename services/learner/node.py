"""Learner node: cuts demonstrations out of the mapped-joint stream, stores them, fits
GMM/GMR skills and serves everything it learned.

Inputs: ``teach/mapped/{arm}`` (every frame, FIFO), ``task/segment`` (start/end/abort),
``task/cmd`` (``learn``). Outputs: ``learner/demos/{id}`` and ``learner/models/{skill}``
(a put when something new is stored, and queryables over the store), ``learner/verdict``
(each demonstration's verdict when it arrives: accepted, or refused with the reasons),
``learner/trajectory`` (the GMR mean and covariance, in seconds, and the range of layouts
the demonstrations covered) and ``faults/{name}`` (what was refused, and why). With
``skill_kind = "tp"`` a `learn` also fits a task-parameterised GMM of the hand path
(:mod:`services.learner.tp_service`), reproduced for a new layout on request
(``learner/reproduce/{skill}``, a query).

A demonstration the robot cannot reproduce safely (joints held at their limits, the gripper in
the table, joints faster than Baxter can move: :mod:`services.learner.feasibility`, thresholds
in ``[learner.feasibility]``) is refused when it ends: it goes to the store's ``rejected/``
shelf, never into a fit, and the verdict says why, so the sequencer asks for another one.

Nothing is announced before it is on disk: a demo or a model is written atomically to
the store first, so a learner restarted on the same ``data_dir`` serves all of it again.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple, cast

import msgspec
import numpy as np
import zenoh

from protocol import codec
from protocol.arrays import NDArray
from protocol.baxter import ARMS, JOINT_SUFFIXES, arm_joint_names, joint_columns
from protocol.messages import (
    Demonstration,
    DemoVerdict,
    Fault,
    Header,
    Lineage,
    MappedJoints,
    Message,
    SegmentEvent,
    SkillModel,
    TaskCommand,
    Trajectory,
)
from services.learner import metrics, tp_skill
from services.learner.feasibility import FeasibilityConfig, Verdict, check_demonstration
from services.learner.gmm import DEFAULT_STATES, GMMParams, fit_gmm
from services.learner.gmr import GMR, to_trajectory
from services.learner.resample import DEFAULT_POINTS, DemoArrays, DemoError, stack, validate
from services.learner.select_states import MAX_STATES, Criterion, select_states
from services.learner.store import DemoStore, StoreError, validate_id
from services.learner.tp_service import TPSkills, hand_paths
from services.runtime import Node, NodeConfig
from services.runtime.clock import stamp_order

# The mapper drives S0, S1, E0 and E1 from the skeleton; the wrist joints are held fixed
# while teaching, so modelling them would only add flat, degenerate dimensions.
DEFAULT_JOINTS: tuple[str, ...] = ("s0", "s1", "e0", "e1")
CRITERIA: tuple[str, ...] = ("bic", "tradeoff")
SKILL_KINDS: tuple[str, ...] = ("joint", "tp")
# A stamp this far behind the newest frame is a clock restart (a replay looping), not jitter.


@dataclass
class LearnerConfig(NodeConfig):
    data_dir: str = "./lfd-data"  # store directory (demos/, models/), written atomically
    arm: str = "right"  # arm whose teach/mapped/{arm} targets are recorded
    skill: str = "assembly"  # skill name given to the demonstrations recorded here
    skill_kind: str = "joint"  # joint: the thesis's joint-space GMM only; tp: also a task-parameterised GMM of the hand path (grasp and place frames), served on learner/reproduce/{skill}
    joints: list[str] = field(default_factory=lambda: list(DEFAULT_JOINTS))  # modelled joints (s0..w2 or full names); default s0,s1,e0,e1
    n_states: int = DEFAULT_STATES  # GMM states (thesis: 5)
    auto_states: bool = False  # choose the number of states in 1..max_states instead
    max_states: int = MAX_STATES  # upper end of the search with auto_states
    states_criterion: str = "bic"  # auto_states criterion: bic | tradeoff (see select_states)
    seed: int = 0  # k-means/EM seed: same demos and seed give the same model
    n_points: int = DEFAULT_POINTS  # spline points per demo, and points of the trajectory
    fit_after_n_demos: int = 0  # fit once >= N demos of the skill are stored; 0 = on `learn` only
    duration_s: float = 0.0  # trajectory duration (s); 0 = mean duration of the demonstrations
    thesis_covariance: bool = False  # trajectory covariance by eq. 5.8, not the exact mixture one
    plot: bool = False  # after each fit also write data_dir/plots/{skill}.png
    preroll_s: float = 3.0  # history kept before a start event (the segmenter reports starts late)
    end_wait_s: float = 0.5  # after an end event, wait this long for frames up to its end stamp
    max_demo_s: float = 600.0  # a recording longer than this is dropped (bounds memory)
    # Section: the teach-time check of each demonstration (services/learner/feasibility.py).
    feasibility: FeasibilityConfig = field(default_factory=FeasibilityConfig)  # joint limits, table, speed: what a refused demonstration did

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.data_dir:
            raise ValueError("data_dir must not be empty")
        if self.arm not in ARMS:
            raise ValueError(f"arm must be one of {ARMS}, got {self.arm!r}")
        try:
            validate_id(self.skill, "skill")
        except StoreError as err:
            raise ValueError(str(err)) from None
        self.joint_names()  # raises ValueError naming the bad joint
        if self.n_states < 1 or self.max_states < 1:
            raise ValueError("n_states and max_states must be at least 1")
        if self.skill_kind not in SKILL_KINDS:
            raise ValueError(f"skill_kind must be one of {SKILL_KINDS}, got {self.skill_kind!r}")
        if self.skill_kind == "tp":
            missing = [j for j in tp_skill.ARM_JOINTS
                       if f"{self.arm}_{j}" not in self.joint_names()]
            if missing:
                raise ValueError(f"skill_kind tp needs the hand path, so joints must include "
                                 f"s0, s1, e0, e1; missing {missing}")
        if self.states_criterion not in CRITERIA:
            raise ValueError(f"states_criterion must be one of {CRITERIA}")
        if self.n_points < 2:
            raise ValueError("n_points must be at least 2")
        if self.fit_after_n_demos < 0:
            raise ValueError("fit_after_n_demos must be >= 0")
        for name in ("duration_s", "preroll_s", "end_wait_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0")
        if not (math.isfinite(self.max_demo_s) and self.max_demo_s > 0):
            raise ValueError("max_demo_s must be positive")
        if not isinstance(self.feasibility, FeasibilityConfig):  # validated itself when made
            raise ValueError(f"feasibility must be a FeasibilityConfig, got {self.feasibility!r}")

    def joint_names(self) -> tuple[str, ...]:
        """The modelled joints as full names (``right_s0`` ...), in the configured order."""
        if not self.joints:
            raise ValueError("joints must name at least one joint")
        names = []
        for j in self.joints:
            suffix = j.removeprefix(f"{self.arm}_")
            if suffix not in JOINT_SUFFIXES:
                raise ValueError(f"joints: {j!r} is not a joint of the {self.arm} arm "
                                 f"(use {', '.join(JOINT_SUFFIXES)})")
            names.append(f"{self.arm}_{suffix}")
        if len(set(names)) != len(names):
            raise ValueError(f"joints: repeated joint in {self.joints}")
        return tuple(names)


class _Frame(NamedTuple):
    stamp_ns: int
    q: np.ndarray  # modelled joints only
    hand: tuple[float, float, float] | None
    source: str
    arm_q: np.ndarray | None  # all seven joints of the arm (for the feasibility check), if sent


@dataclass
class _Recording:
    demo_id: str
    start_ns: int
    thresholds: dict[str, float]


class LearnError(Exception):
    """Learning could not run (no usable demonstrations); the message says why."""


class LearnerNode(Node):
    """Records demonstrations between segment events, stores them, fits GMM/GMR skills on
    `learn` and serves learner/demos/* and learner/models/* from its store."""

    kind = "learner"
    Config = LearnerConfig
    inputs = ("mapped", "task_segment", "task_cmd")
    outputs = ("demo", "demo_verdict", "model", "trajectory", "reproduce")
    config: LearnerConfig

    async def setup(self) -> None:
        c = self.config
        self.joints = c.joint_names()
        self.arm_joints = arm_joint_names(c.arm)
        self.store = await asyncio.to_thread(DemoStore, c.data_dir)
        # The store is touched by the loop (saves), fit workers and Zenoh query threads.
        self._store_lock = threading.Lock()
        self._fit_lock = asyncio.Lock()  # one fit at a time; requests queue up
        self._frames: deque[_Frame] = deque()
        self._recording: _Recording | None = None
        self._columns: dict[tuple[str, ...], np.ndarray | None] = {}
        self._arm_columns: dict[tuple[str, ...], np.ndarray | None] = {}
        self.last_fit: dict[str, float] = {}  # figures of the latest fit (for logs and tests)
        if self.store.problems:
            self.counters.last_error = (f"store: skipped {len(self.store.problems)} file(s), "
                                        f"first {self.store.problems[0]}")
        self.trajectory_out = self.publisher(self.keys.trajectory)
        self.verdict_out = self.publisher(self.keys.demo_verdict)
        self.fault_out = self.publisher(self.keys.fault(self.name))
        # FIFO, not latest: a demonstration is every frame, not the newest one.
        self.subscribe(self.keys.mapped(c.arm), self.on_mapped, delivery="fifo")
        self.subscribe(self.keys.task_segment, self.on_segment)
        self.subscribe(self.keys.task_cmd, self.on_command)
        self.queryable(self.keys.pattern("demo"), self._serve_demos)
        self.queryable(self.keys.pattern("model"), self._serve_models)
        self.tp = TPSkills(self.store, self._store_lock, self.keys, c.arm, c.n_points,
                           c.duration_s)
        self.queryable(self.keys.pattern("reproduce"), self.tp.answer)
        # scikit-learn takes 1-2 s to import: pay that now, in the background, not at `learn`.
        self.spawn(asyncio.to_thread(importlib.import_module, "sklearn.mixture"), name="warm-up")
        self.log.info("store %s: %d demos, %d models", c.data_dir,
                      len(self.store.list_demos()), len(self.store.list_models()))

    # ------------------------------------------------------------------ recording

    def on_mapped(self, key: str, msg: MappedJoints) -> None:
        if not msg.ok:
            return  # the mapper could not map this frame: a gap, not a sample
        cols = self._column_index(key, msg.names)
        if cols is None:
            return
        stamp = msg.header.stamp_ns
        order = stamp_order(self._frames[-1].stamp_ns if self._frames else None, stamp)
        if order == "stale":
            return  # duplicate or out of order: time must increase within a demo
        if order == "reset":
            self._clock_reset(stamp)
        hand = msg.hand_position
        ok_hand = hand is not None and len(hand) == 3 and all(map(math.isfinite, hand))
        names = tuple(msg.names)
        if names not in self._arm_columns:
            self._arm_columns[names] = joint_columns(names, self.arm_joints)
        arm_cols = self._arm_columns[names]
        positions = msg.positions.numpy()
        self._frames.append(_Frame(stamp, np.array(positions[cols], dtype=float),
                                   tuple(hand) if ok_hand else None, msg.header.source,
                                   None if arm_cols is None else np.array(positions[arm_cols],
                                                                          dtype=float)))
        rec = self._recording
        if rec is not None and stamp - rec.start_ns > self.config.max_demo_s * 1e9:
            self._recording = None
            self._fault("demo_too_long", f"demo {rec.demo_id!r} ran over max_demo_s = "
                        f"{self.config.max_demo_s:g} s without an end: dropped", key)
        self._prune()

    def _column_index(self, key: str, names: list[str]) -> np.ndarray | None:
        """Positions of the modelled joints in a frame's names (cached per name list)."""
        names_t = tuple(names)
        if names_t not in self._columns:
            cols = self._columns[names_t] = joint_columns(names_t, self.joints)
            if cols is None:
                missing = [j for j in self.joints if j not in names_t]
                self.counters.last_error = f"{key}: frames lack modelled joints {missing}"
                self.log.warning("%s: frames lack modelled joints %s; ignored", key, missing)
        return self._columns[names_t]

    def _clock_reset(self, stamp: int) -> None:
        self._frames.clear()
        rec, self._recording = self._recording, None
        self.log.warning("mapped stamps jumped back to %d: history cleared", stamp)
        if rec is not None:
            self._fault("clock_reset", f"stamps jumped back during demo {rec.demo_id!r}: dropped")

    def _prune(self) -> None:
        if not self._frames:
            return
        rec = self._recording
        preroll_ns = int(self.config.preroll_s * 1e9)
        floor = rec.start_ns if rec else self._frames[-1].stamp_ns - preroll_ns
        while self._frames and self._frames[0].stamp_ns < floor:
            self._frames.popleft()

    async def on_segment(self, key: str, ev: SegmentEvent) -> None:
        if ev.arm != self.config.arm:
            return  # another learner's arm
        if ev.event == "start":
            if self._recording is not None:
                self._fault("demo_superseded", f"start of demo {ev.demo_id!r} while "
                            f"{self._recording.demo_id!r} was recording: that one is dropped", key)
            start = ev.start_stamp_ns or ev.header.stamp_ns
            self._recording = _Recording(ev.demo_id, start, dict(ev.thresholds))
            if self._frames and self._frames[0].stamp_ns > start:
                self.log.warning("demo %s: history starts %.3f s after its start stamp",
                                 ev.demo_id, (self._frames[0].stamp_ns - start) * 1e-9)
            self._prune()
        elif ev.event == "abort":
            if self._recording is not None and ev.demo_id in ("", self._recording.demo_id):
                self.log.info("demo %s aborted (%s): dropped", ev.demo_id, ev.reason)
                self._recording = None
                self._prune()
        else:
            await self._finish(key, ev)

    async def _finish(self, key: str, ev: SegmentEvent) -> None:
        """An end event: cut the demo at its stamps, store it, then announce it."""
        rec = self._recording
        if rec is None or rec.demo_id != ev.demo_id:
            self._fault("end_without_start", f"end of demo {ev.demo_id!r} without its start "
                        "(nothing recorded)", key)
            return
        start_ns = ev.start_stamp_ns or rec.start_ns
        end_ns = ev.end_stamp_ns or (self._frames[-1].stamp_ns if self._frames else 0)
        # The end event and the last frames travel on different keys: give the frames
        # up to the end stamp a moment to arrive.
        deadline = time.monotonic() + self.config.end_wait_s
        while ((not self._frames or self._frames[-1].stamp_ns < end_ns)
               and time.monotonic() < deadline):
            await asyncio.sleep(0.01)
        frames = [f for f in self._frames if start_ns <= f.stamp_ns <= end_ns]
        self._recording = None
        self._prune()
        try:
            demo = self._build_demo(ev, rec, start_ns, end_ns, frames)
        except DemoError as err:
            self._fault("demo_refused", str(err), key)
            self._verdict(ev.demo_id, Verdict(False, (err.reason,)), "")
            return
        verdict = self._check(demo, frames)
        if not verdict.accepted:
            await self._refuse(ev.demo_id, demo, verdict, key)
            return
        try:
            demo, n_stored = await asyncio.to_thread(self._save_demo, demo)
        except (OSError, StoreError) as err:
            self._fault("store_failed", f"demo {demo.demo_id!r} not stored: {err}", key)
            return
        self._announce(self.keys.demo(demo.demo_id), demo)
        self._verdict(ev.demo_id, verdict, f"demos/{demo.demo_id}")
        self.log.info("demo %s stored: %d samples, %.2f s (%d demos of %s)", demo.demo_id,
                      demo.times.shape[0], float(demo.times.numpy()[-1]), n_stored, demo.skill)
        n = self.config.fit_after_n_demos
        if n and n_stored >= n:
            self.spawn(self._fit(demo.skill, end_ns), name=f"fit {demo.skill}")

    def _build_demo(self, ev: SegmentEvent, rec: _Recording, start_ns: int, end_ns: int,
                    frames: list[_Frame]) -> Demonstration:
        name = f"demo {ev.demo_id!r}"
        try:
            validate_id(ev.demo_id, "demo id")
        except StoreError as err:
            raise DemoError(name, str(err)) from None
        if not frames:
            raise DemoError(name, "no mapped frames between its start and end stamps")
        stamps = np.array([f.stamp_ns for f in frames], dtype=np.int64)
        times = (stamps - stamps[0]) * 1e-9
        q = np.stack([f.q for f in frames])
        validate(DemoArrays(name, times, q, self.joints))  # too short, NaN, time order
        hand = None
        if any(f.hand is not None for f in frames):
            # Missing hand samples stay NaN: the joints are the demo, the hand is context.
            hand = np.array([f.hand if f.hand is not None else (math.nan,) * 3 for f in frames])
        sources = sorted({f.source for f in frames if f.source})
        return Demonstration(
            header=Header(stamp_ns=end_ns, source=self.name),
            demo_id=ev.demo_id, skill=self.config.skill, arm=self.config.arm,
            joint_names=list(self.joints), times=NDArray.of(times, "<f8"),
            positions=NDArray.of(q, "<f8"),
            hand_track=None if hand is None else NDArray.of(hand, "<f8"),
            lineage=Lineage(
                source=f"{self.keys.mapped(self.config.arm)} from {','.join(sources) or '?'}",
                segment_start_ns=start_ns, segment_end_ns=end_ns,
                segmentation=dict(ev.thresholds or rec.thresholds),
                obstacle_clearance_m=ev.obstacle_clearance_m),
        )

    def _check(self, demo: Demonstration, frames: list[_Frame]) -> Verdict:
        """The feasibility check on the demo's seven arm joints (its modelled joints only,
        without the table check, when the frames did not carry all seven)."""
        times = demo.times.numpy()
        if all(f.arm_q is not None for f in frames):
            names: tuple[str, ...] = self.arm_joints
            q = np.stack([cast(np.ndarray, f.arm_q) for f in frames])
        else:
            names, q = self.joints, demo.positions.numpy()
        try:
            return check_demonstration(times, names, q, self.config.arm,
                                       self.config.feasibility)
        except ValueError as err:  # a demo that cannot be checked is not taken unchecked
            return Verdict(False, (f"could not be checked: {err}",))

    async def _refuse(self, demo_id: str, demo: Demonstration, verdict: Verdict,
                      key: str) -> None:
        """Keep a refused demo on the rejected/ shelf (never learned from) and say why."""
        why = "; ".join(verdict.reasons)
        try:
            demo, _ = await asyncio.to_thread(self._save_demo, demo, True)
            stored_as = f"rejected/{demo.demo_id}"
        except (OSError, StoreError) as err:
            self.log.warning("refused demo %s not kept: %s", demo_id, err)
            stored_as = ""
        self.counters.last_error = f"demo_infeasible: demo {demo_id!r}: {why}"
        self.log.warning("demo %s refused: %s%s", demo_id, why,
                         f" (kept as {stored_as})" if stored_as else "")
        self._verdict(demo_id, verdict, stored_as)

    def _verdict(self, demo_id: str, verdict: Verdict, stored_as: str) -> None:
        self.verdict_out.put(DemoVerdict(
            header=Header(stamp_ns=self.now_ns(), source=self.name), demo_id=demo_id,
            skill=self.config.skill, arm=self.config.arm, accepted=verdict.accepted,
            reasons=list(verdict.reasons), figures=dict(verdict.figures),
            notes=list(verdict.notes), stored_as=stored_as))
        if verdict.notes:
            self.log.info("demo %s: %s", demo_id, "; ".join(verdict.notes))

    def _save_demo(self, demo: Demonstration,
                   rejected: bool = False) -> tuple[Demonstration, int]:
        """Store (worker thread) on the demos/ shelf, or on rejected/; an id already taken
        there gets a suffix, so nothing is overwritten (a restarted sequencer numbering its
        demos from 1 again must not erase old ones)."""
        with self._store_lock:
            taken = set(self.store.list_rejected() if rejected else self.store.list_demos())
            if demo.demo_id in taken:
                base, n = demo.demo_id[:120], 2
                while f"{base}-{n}" in taken:
                    n += 1
                self.log.warning("demo id %s already stored: saved as %s-%d", demo.demo_id, base, n)
                demo = msgspec.structs.replace(demo, demo_id=f"{base}-{n}")
            if rejected:
                self.store.save_rejected(demo)
                return demo, len(self.store.list_rejected())
            self.store.save_demo(demo)
            return demo, len(self.store.list_demos(demo.skill))

    # ------------------------------------------------------------------ learning

    async def on_command(self, key: str, cmd: TaskCommand) -> None:
        if cmd.command == "learn":
            self.spawn(self._fit(cmd.skill, cmd.header.stamp_ns), name=f"fit {cmd.skill}")
        elif cmd.command == "reproduce" and not self._fit_lock.locked():
            self._replay_model(cmd.skill)
        elif cmd.command in ("abort", "reset") and self._recording is not None:
            self.log.info("demo %s dropped on %s", self._recording.demo_id, cmd.command)
            self._recording = None
            self._prune()

    async def _fit(self, skill: str, stamp_ns: int) -> None:
        async with self._fit_lock:
            try:
                # EM takes tens to hundreds of ms: off the loop, which keeps recording.
                model, traj, figures, tp_error = await asyncio.to_thread(
                    self._fit_blocking, skill, stamp_ns)
            except Exception as err:  # any failure must reach the sequencer, not only the log
                if not isinstance(err, (LearnError, StoreError, ValueError, OSError)):
                    self.log.exception("fit of %s failed", skill)
                self._fault("learn_failed", f"skill {skill!r}: {err}", self.keys.task_cmd)
                return
        self.last_fit = figures
        if tp_error:
            self._fault("tp_learn_failed", tp_error, self.keys.task_cmd)
        elif "tp_fit_ms" in figures:
            self.log.info("skill %s: TP model fitted in %.0f ms", skill, figures["tp_fit_ms"])
        self._announce(self.keys.model(skill), model)
        self.trajectory_out.put(traj)
        self.log.info("skill %s: %d states over %d demos in %.0f ms, M1 %.4f rad, %.2f s",
                      skill, model.n_states, len(model.demo_ids), figures["fit_ms"],
                      figures["m1_rad"], figures["duration_s"])

    def _replay_model(self, skill: str) -> None:
        """Publish the trajectory of the skill's stored model (GMR again, no refit), so a
        reproduction after a restart, or in another session, uses what was learned."""
        with self._store_lock:
            if skill not in self.store.list_models():
                return  # never learned here: the sequencer has its own check
            try:
                model = self.store.load_model(skill)
            except StoreError as err:
                self._fault("model_unreadable", f"skill {skill!r}: {err}", self.keys.model(skill))
                return
        params = GMMParams.from_skill_model(model)
        joints = list(model.variables[1:])
        n = int(model.lineage.get("n_points", self.config.n_points))
        duration = self.config.duration_s or float(model.lineage.get("duration_s", "nan"))
        if not (math.isfinite(duration) and duration > 0):
            self._fault("model_unreadable", f"skill {skill!r}: no duration in its lineage",
                        self.keys.model(skill))
            return
        u = np.linspace(0.0, 1.0, n)
        mean, cov = GMR.from_params(params).predict(u, thesis_covariance=self.config.thesis_covariance)
        traj = to_trajectory(skill, model.lineage.get("arm", self.config.arm), joints,
                             u * duration, mean, cov)
        traj.header = Header(stamp_ns=self.now_ns(), source=self.name)
        traj.demo_range = tp_skill.range_from_lineage(model.lineage)
        traj.demo_clearance_m = tp_skill.clearance_from_lineage(model.lineage)
        self.trajectory_out.put(traj)
        self.log.info("skill %s: trajectory of the stored model (%d states, %.2f s) published",
                      skill, model.n_states, duration)

    def _fit_blocking(self, skill: str,
                      stamp_ns: int) -> tuple[SkillModel, Trajectory, dict[str, float], str]:
        """Load the skill's demos, fit, regress, store the model (worker thread): the model,
        its trajectory, figures and why no TP model was made ("" when one was or none was
        asked for)."""
        c = self.config
        with self._store_lock:
            ids = self.store.list_demos(skill)
            demos = []
            for demo_id in ids:
                with contextlib.suppress(StoreError):  # damaged since the scan: logged, skipped
                    demos.append(self.store.load_demo(demo_id))
        usable, excluded = [], []
        for d in demos:
            if all(j in d.joint_names for j in self.joints):
                cols = [d.joint_names.index(j) for j in self.joints]
                usable.append((d.demo_id, DemoArrays(f"demo {d.demo_id}", d.times.numpy(),
                                                     d.positions.numpy()[:, cols], self.joints)))
            else:
                excluded.append(d.demo_id)  # recorded with other joints (another config)
        if excluded:
            self.log.warning("skill %s: demos %s lack joints %s: not used", skill, excluded,
                             list(self.joints))
        if not usable:
            raise LearnError(f"no stored demonstrations of skill {skill!r} with joints "
                             f"{list(self.joints)} in {c.data_dir}")
        demo_ids = [i for i, _ in usable]
        stacked = stack([a for _, a in usable], c.n_points, time="normalised")
        mean_duration = float(np.mean(stacked.durations))
        duration = c.duration_s or mean_duration
        lineage = {
            "time_basis": "normalised", "t_min": "0", "t_max": "1", "arm": c.arm,
            "n_points": str(c.n_points), "mean_duration_s": repr(mean_duration),
            "duration_s": repr(duration), "learner": self.name,
        }
        if excluded:
            lineage["excluded_demos"] = ";".join(excluded)
        t0 = time.perf_counter()
        if c.auto_states:
            ks = range(1, min(c.max_states, stacked.data.shape[0]) + 1)
            criterion = cast(Criterion, c.states_criterion)
            sel = select_states(stacked, ks, criterion=criterion, seed=c.seed)
            best = sel.model
            lineage["states_selection"] = c.states_criterion
            params = GMMParams(best.variables, best.priors, best.means, best.covariances,
                               best.fit, {**best.lineage, **lineage}, tuple(demo_ids))
        else:
            params = fit_gmm(stacked.data, stacked.variables, c.n_states, seed=c.seed,
                             lineage=lineage, demo_ids=demo_ids)
        fit_ms = (time.perf_counter() - t0) * 1e3
        u = np.linspace(0.0, 1.0, c.n_points)
        mean, cov = GMR.from_params(params).predict(u, thesis_covariance=c.thesis_covariance)
        m1 = metrics.m1(mean, stacked.demos()[:, :, 1:])
        params.lineage.update({"fit_ms": f"{fit_ms:.1f}", "m1_rad": repr(m1)})
        # The layouts the demonstrations covered, from their hand paths (none without S0-E1).
        hands = hand_paths(c.arm, self.joints, stacked.demos())
        skill_range = None if hands is None else tp_skill.demo_range(hands[:, 0], hands[:, -1])
        range_entries = {} if skill_range is None else tp_skill.range_lineage(skill_range)
        # The least margin the demonstrations kept over an obstacle they carried over: the
        # executor keeps reproductions at least that high (Trajectory.demo_clearance_m).
        used = [d for d in demos if d.demo_id in demo_ids]
        over = [d.lineage.obstacle_clearance_m for d in used
                if d.lineage.obstacle_clearance_m is not None]
        clearance = tp_skill.demo_clearance(over)
        range_entries.update(tp_skill.clearance_lineage(clearance, len(over)))
        if clearance is not None:
            self.log.info("skill %s: %d of %d demos carried over an obstacle, least clearance "
                          "%.1f mm", skill, len(over), len(used), clearance * 1e3)
        params.lineage.update(range_entries)
        header = Header(stamp_ns=stamp_ns or self.now_ns(), source=self.name)
        model = params.to_skill_model(skill)
        model.header = header
        # Real seconds: the executor plays it back at the demonstrations' own pace.
        traj = to_trajectory(skill, c.arm, self.joints, u * duration, mean, cov)
        traj.header = Header(stamp_ns=header.stamp_ns)
        traj.demo_range = skill_range
        traj.demo_clearance_m = clearance
        figures: dict[str, float] = {}
        tp_error = ""  # why this fit made no TP model ("": made one, or not asked to)
        if c.skill_kind == "tp" and hands is not None:  # stored before the joint model is announced
            # A TP fit that fails (one layout only, a demo with no direction) leaves the joint
            # skill as it is, and says so.
            try:
                tp_model = self.tp.fit(skill, demo_ids, stacked.demos(), hands, c.n_states,
                                       c.seed, {**lineage, **range_entries}, header)
                figures["tp_fit_ms"] = float(tp_model.lineage["fit_ms"])
            except ValueError as err:  # ModelError included
                tp_error = f"skill {skill!r}: no TP model: {err}"
        with self._store_lock:
            self.store.save_model(model)  # on disk before anyone hears of it
        if c.plot:
            self._plot(skill, params, stacked.demos())
        return model, traj, {"fit_ms": fit_ms, "m1_rad": m1, "duration_s": duration,
                             "n_demos": float(len(demo_ids)), "n_states": float(params.n_states),
                             **figures}, tp_error

    def _plot(self, skill: str, params: GMMParams, demos: np.ndarray) -> None:
        from services.learner.plots import plot_model  # matplotlib only when asked for

        path = Path(self.config.data_dir) / "plots" / f"{skill}.png"
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            plot_model(path, params, list(demos), time_label="t (normalised)",
                       title=f"{skill}: GMM ({params.n_states} states), {len(demos)} demos")
        except Exception as err:  # a plot is a convenience: it never fails a fit
            self.counters.last_error = f"plot {path}: {err!r}"
            self.log.warning("plot %s failed: %r", path, err)

    # ------------------------------------------------------------------ serving

    def _serve_demos(self, key_expr: str, params: str) -> list[tuple[str, Message]]:
        """Every stored demo the query's key matches (``?skill=NAME`` narrows to one skill)."""
        want, skill = zenoh.KeyExpr(key_expr), _param(params, "skill")
        out: list[tuple[str, Message]] = []
        with self._store_lock:
            for demo_id in self.store.list_demos():
                key = self.keys.demo(demo_id)
                if not want.intersects(zenoh.KeyExpr(key)):
                    continue
                with contextlib.suppress(StoreError):  # damaged since the scan: not served
                    demo = self.store.load_demo(demo_id)
                    if skill is None or demo.skill == skill:
                        out.append((key, demo))
        return out

    def _serve_models(self, key_expr: str, params: str) -> list[tuple[str, Message]]:
        want = zenoh.KeyExpr(key_expr)
        out: list[tuple[str, Message]] = []
        with self._store_lock:
            for skill in self.store.list_models():
                key = self.keys.model(skill)
                if want.intersects(zenoh.KeyExpr(key)):
                    with contextlib.suppress(StoreError):
                        out.append((key, self.store.load_model(skill)))
        return out

    # ------------------------------------------------------------------ output helpers

    def _announce(self, key: str, msg: Demonstration | SkillModel) -> None:
        """Put a stored item once on its own key. Not a declared publisher: ids are unbounded,
        and these keys are queryables, whose Publisher default would drop under congestion."""
        self.session.put(key, codec.encode(msg), congestion_control=zenoh.CongestionControl.BLOCK)
        self.counters.outgoing(key)

    def _fault(self, code: str, message: str, key: str = "") -> None:
        self.counters.last_error = f"{code}: {message}"
        self.log.warning("%s: %s", code, message)
        self.fault_out.put(Fault(node=self.name, code=code, message=message, key=key))


def _param(params: str, name: str) -> str | None:
    """One value of a Zenoh selector's parameters (``a=1;b=2``)."""
    for item in params.split(";"):
        k, _, v = item.partition("=")
        if k.strip() == name:
            return v.strip()
    return None
