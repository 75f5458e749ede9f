"""``lfd follow``: a recorded Kinect skeleton drives the simulated Baxter live (thesis §4.5).

One process, one loopback Zenoh bus, every node an asyncio task: the simulator bridge
(scene_teach, head and wrist cameras off), the skeleton replay (the recording, posing the
puppet across the table so a film shows the person beside the robot), the smoother, the
mapper and the executor in follow mode, the same chain a live Kinect feeds. A small operator
keeps the executor following (a new follow goal whenever one ends) and records what went
over the bus: the mapped targets, the commands the safety layer let through, and the arm's
measured joints.

The replay holds the recording's first frame until the arm has reached its pose, or as near
as the safety layer lets it (the commands settled, the arm still), for at most
``--lead-in`` seconds: from the home pose the
executor catches up with a distant target at a fraction of the speed limit, and the
recordings are only five to seven seconds long. Only the played part is scored.

What it reports (:func:`follow_metrics`, pure): how many frames mapped, why the others did
not, how often the safety layer cut a target short (speed and step limits), and how well the
arm followed: per joint, the RMS difference between the measured angle and the target of
``lag`` seconds earlier, at no lag and at the lag that fits best (the pipeline's and the
servos' delay). Results go to ``--out``: ``summary.json``, ``follow.png`` (target, command and
measured angle of S0, S1, E0, E1 against time) and, with ``--video``, ``follow.mp4``.

``lfd/cli.py`` calls :func:`register` with its subparsers.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from protocol.baxter import arm_joint_names, joint_columns
from protocol.messages import ExecutorGoal, ExecutorResult, JointCommand, JointState, MappedJoints
from services.runtime import DEFAULT_PORT, BusConfig, Node, NodeConfig, run_node

MAPPED = slice(0, 4)  # S0, S1, E0, E1: the joints the skeleton drives (W0-W2 are fixed)
MAPPED_NAMES = ("s0", "s1", "e0", "e1")
LAGS_S = np.arange(0.0, 1.005, 0.01)  # candidate lags of the arm behind its targets (s)
STALE_S = 0.2  # a target older than this at a sample is not scored (the executor's deadman)
LIMITED_RAD = 1e-3  # a command this far from its target was cut short by the safety layer
CAUGHT_UP_RAD = 0.02  # the commands towards the held first frame have settled: play
SETTLE_S = 0.3  # ... over this long


# --------------------------------------------------------------------------- metrics (pure)


def _latest(times: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Index of the last ``times`` entry at or before each ``at`` (-1 where none is)."""
    return np.searchsorted(times, at, side="right") - 1


def follow_metrics(target_t: np.ndarray, target_q: np.ndarray, state_t: np.ndarray,
                   state_q: np.ndarray, cmd_t: np.ndarray, cmd_q: np.ndarray,
                   lags: np.ndarray = LAGS_S, stale_s: float = STALE_S) -> dict[str, Any]:
    """How well the arm followed its targets. Times in seconds on one clock, ascending;
    ``*_q`` (n, 7) joint angles in rad. Targets are the mapped ones that could be mapped.

    For each lag L, each measured sample at t is compared with the latest target at t - L
    (skipped when that target is older than ``stale_s``): the RMS per joint of S0-E1, in
    degrees, at L = 0 and at the L with the least mean square over those joints. A command is
    "limited" when it differs from the latest target at its time by over 1 mrad on any
    joint: the safety layer's speed or step limit cut it short."""
    target_t, state_t, cmd_t = (np.asarray(a, dtype=np.float64) for a in (target_t, state_t, cmd_t))
    target_q, state_q, cmd_q = (np.asarray(a, dtype=np.float64).reshape(-1, 7)
                                for a in (target_q, state_q, cmd_q))
    for name, t, q in (("target", target_t, target_q), ("state", state_t, state_q),
                       ("command", cmd_t, cmd_q)):
        if t.shape[0] != q.shape[0]:
            raise ValueError(f"{name}: {t.shape[0]} times but {q.shape[0]} joint vectors")
        if np.any(np.diff(t) < 0):
            raise ValueError(f"{name} times must be ascending")
    out: dict[str, Any] = {"targets": int(target_t.size), "states": int(state_t.size),
                           "commands": int(cmd_t.size)}
    if target_t.size == 0 or state_t.size == 0:
        out["scored_samples"] = 0
        return out

    def errors(lag: float) -> tuple[np.ndarray, np.ndarray]:
        at = state_t - lag
        k = _latest(target_t, at)
        use = (k >= 0) & (at - target_t[np.maximum(k, 0)] <= stale_s)
        return (state_q[use, MAPPED] - target_q[k[use], MAPPED]), use

    cost = []
    for lag in lags:
        e, _ = errors(float(lag))
        cost.append(float(np.mean(e**2)) if e.size else math.inf)
    best = int(np.argmin(cost))
    e0, use0 = errors(0.0)
    eb, _ = errors(float(lags[best]))

    def rms_deg(e: np.ndarray) -> dict[str, float]:
        if e.size == 0:
            return {n: math.nan for n in MAPPED_NAMES}
        r = np.degrees(np.sqrt(np.mean(e**2, axis=0)))
        return {n: round(float(v), 3) for n, v in zip(MAPPED_NAMES, r, strict=True)}

    out.update({
        "scored_samples": int(use0.sum()),
        "rms_deg_no_lag": rms_deg(e0),
        "best_lag_s": round(float(lags[best]), 3),
        "rms_deg_at_best_lag": rms_deg(eb),
        "p95_worst_joint_deg_at_best_lag": (
            round(float(np.degrees(np.percentile(np.abs(eb).max(axis=1), 95))), 3)
            if eb.size else math.nan),
    })
    if cmd_t.size:
        k = _latest(target_t, cmd_t)
        has = k >= 0
        gap = np.abs(cmd_q[has] - target_q[k[has]]).max(axis=1)
        out["limited_share"] = round(float(np.mean(gap > LIMITED_RAD)), 4) if gap.size else 0.0
    return out


# --------------------------------------------------------------------------- the operator


class FollowOperator(Node):
    """Keeps the executor following one arm and records targets, commands and joint states
    (receipt times on this process's monotonic clock)."""

    kind = "follow_operator"
    inputs = ("mapped", "cmd_joints", "joint_states", "executor_result")
    outputs = ("executor_goal",)

    def __init__(self, arm: str, bus: BusConfig | None = None) -> None:
        super().__init__(NodeConfig(name="follow_operator"), bus)
        self.arm = arm
        self.names = arm_joint_names(arm)
        self.goals = 0
        self.follow_ends: list[str] = []
        self.stopped = ""  # why following ended for good ("" while it goes on)
        self.stopped_detail: dict[str, float] = {}
        self.mapped: list[tuple[float, bool, str, np.ndarray | None]] = []
        self.commands: list[tuple[float, np.ndarray]] = []
        self.states: list[tuple[float, np.ndarray]] = []
        self._index: tuple[tuple[str, ...], np.ndarray | None] = ((), None)

    async def setup(self) -> None:
        self.goal_out = self.publisher(self.keys.executor_goal)
        self.subscribe(self.keys.mapped(self.arm), self.on_mapped, delivery="fifo")
        self.subscribe(self.keys.cmd_joints(self.arm), self.on_command, delivery="fifo")
        self.subscribe(self.keys.joint_states, self.on_state, delivery="fifo")
        self.subscribe(self.keys.executor_result, self.on_result, delivery="fifo")

    def follow(self) -> None:
        self.goals += 1
        self.goal_out.put(ExecutorGoal(goal_id=f"follow-{self.goals}", action="follow",
                                       arm=self.arm, timeout_s=3600.0))

    def on_result(self, key: str, msg: ExecutorResult) -> None:
        """Stale targets (a frame that could not be mapped, a slow hop) end a follow goal
        and it is asked for again, as the sequencer does while teaching; anything else (the
        collision net: the arm hit something) ends following, and the arm stays held."""
        if msg.action != "follow" or msg.goal_id != f"follow-{self.goals}":
            return
        self.follow_ends.append(msg.cause or "ok")
        if msg.cause.startswith(("deadman", "timeout")) and self._state == "running":
            self.follow()
        else:
            self.stopped = msg.cause
            self.stopped_detail = dict(msg.detail)

    def on_mapped(self, key: str, msg: MappedJoints) -> None:
        q = self._arm_vector(tuple(msg.names), msg.positions.numpy()) if msg.ok else None
        self.mapped.append((time.monotonic(), msg.ok, msg.reason, q))

    def on_command(self, key: str, msg: JointCommand) -> None:
        q = self._arm_vector(tuple(msg.names), msg.positions.numpy())
        if q is not None:
            self.commands.append((time.monotonic(), q))

    def on_state(self, key: str, msg: JointState) -> None:
        q = self._arm_vector(tuple(msg.names), msg.position.numpy())
        if q is not None:
            self.states.append((time.monotonic(), q))

    def _arm_vector(self, names: tuple[str, ...], values: np.ndarray) -> np.ndarray | None:
        """This arm's 7 joints in order, or None when a name is missing."""
        if names != self._index[0]:
            self._index = (names, joint_columns(names, self.names))
        idx = self._index[1]
        return None if idx is None else np.asarray(values, dtype=np.float64)[idx]

    async def main(self) -> int:
        await asyncio.sleep(0.3)  # routes to the executor settle
        self.follow()
        await asyncio.Event().wait()
        return 0

    def caught_up(self, tolerance: float = CAUGHT_UP_RAD) -> bool:
        """The arm has done what it can towards the held first frame: the commands of the
        last 0.3 s are within ``tolerance`` of each other (on the target, or stopped short of
        it by the safety layer's table guard) and the arm has settled (its last two joint
        states agree to 1 mrad; contact may hold it off the command)."""
        if not self.mapped or len(self.states) < 2 or not self.commands:
            return False
        t_last = self.commands[-1][0]
        if t_last - self.commands[0][0] < SETTLE_S:
            return False
        recent = np.stack([q for t, q in self.commands if t >= t_last - SETTLE_S])
        still = np.ptp(recent[:, MAPPED], axis=0).max() < tolerance
        settled = np.max(np.abs(self.states[-1][1] - self.states[-2][1])) < 1e-3
        return bool(still and settled)

    def arrays(self, since: float) -> dict[str, np.ndarray]:
        """What was recorded from monotonic time ``since`` on, as arrays (t relative to it)."""
        def pick(rows: list[tuple[float, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
            rows = [r for r in rows if r[0] >= since]
            t = np.array([r[0] - since for r in rows])
            return t, (np.stack([r[1] for r in rows]) if rows else np.zeros((0, 7)))

        tt, tq = pick([(t, q) for t, ok, _, q in self.mapped if ok and q is not None])
        ct, cq = pick(self.commands)
        st, sq = pick(self.states)
        return {"target_t": tt, "target_q": tq, "cmd_t": ct, "cmd_q": cq, "state_t": st,
                "state_q": sq}


# --------------------------------------------------------------------------- the session


@dataclass
class FollowOptions:
    """What ``lfd follow`` runs."""

    file: str
    arm: str = "right"  # the robot arm that follows
    mirror: bool = False  # the teacher's other arm drives it, as in a mirror
    lead_in_s: float = 15.0  # the first frame is held until the arm is on it, at most this long
    out: str = "lfd-follow-out"
    video: bool = False
    seed: int = 1


FOLLOW_NODES = ("sim_bridge", "smoother", "mapper", "executor", "skeleton_replay")  # by registry name


def node_configs(opt: FollowOptions) -> dict[str, NodeConfig]:
    """The config of every node of a follow session (the operator aside), by registry name:
    its table in deploy/sessions/follow.toml plus the options."""
    from lfd.sessions import check_session, make_config, session_file

    session = session_file("follow")
    check_session(session, FOLLOW_NODES)
    video = str(Path(opt.out) / "follow.mp4") if opt.video else ""
    options: dict[str, dict[str, Any]] = {
        "sim_bridge": {"seed": opt.seed, "video_path": video},
        "mapper": {"arms": [opt.arm], "mirror": opt.mirror},
        "executor": {"arm": opt.arm},
        "skeleton_replay": {"file": opt.file, "hold_first_s": opt.lead_in_s},
    }
    return {name: make_config(session, name, **options.get(name, {})) for name in FOLLOW_NODES}


def build_nodes(opt: FollowOptions, bus: BusConfig) -> dict[str, Node]:
    """The nodes of a follow session (the operator included), not yet running."""
    from services.runtime.registry import node_class

    configs = node_configs(opt)
    made = {name: node_class(name)(configs[name], bus) for name in FOLLOW_NODES}
    return {"sim_bridge": made["sim_bridge"], "smoother": made["smoother"],
            "mapper": made["mapper"], "executor": made["executor"],
            "operator": FollowOperator(opt.arm, bus), "replay": made["skeleton_replay"]}


async def run_session(opt: FollowOptions, bus: BusConfig,
                      printer: Any = print) -> tuple[int, dict[str, Node], float | None]:
    """Play the recording once with the robot following; (exit code, nodes, the monotonic
    time the recording started playing, after the lead-in)."""
    from lfd.teach import wait_running

    nodes = build_nodes(opt, bus)
    tasks: dict[str, asyncio.Task[Any]] = {}
    replay = nodes["replay"]
    code = 0
    try:
        for name in ("sim_bridge", "smoother", "mapper", "executor", "operator"):
            tasks[name] = asyncio.create_task(nodes[name].run(install_signals=False))
            await wait_running(nodes[name], tasks[name])
        printer(f"lfd follow: nodes up; holding the first frame until the arm is on it "
                f"(at most {opt.lead_in_s:g} s), then playing {opt.file}")
        tasks["replay"] = asyncio.create_task(replay.run(install_signals=False))
        op: FollowOperator = nodes["operator"]  # type: ignore[assignment]
        t_report = time.monotonic() + 1.0
        held = True
        stop_reported = False
        while not tasks["replay"].done():
            if op.stopped and not stop_reported:
                stop_reported = True
                printer(f"  following stopped: {op.stopped} {op.stopped_detail}")
            if held and op.caught_up():
                replay.release_hold()  # type: ignore[attr-defined]
                held = False
                printer("  the arm is on the first frame's pose (as near as it may go): playing")
            done = [n for n, t in tasks.items() if t.done() and n != "replay"]
            if done:
                printer(f"lfd follow: node {done[0]} stopped early")
                code = 1
                break
            if time.monotonic() >= t_report:
                t_report += 1.0
                printer(f"  {getattr(replay, 'frames_sent', 0)} frames sent, "
                        f"{sum(ok for _, ok, _, _ in op.mapped)} mapped, "
                        f"{len(op.commands)} commands")
            await asyncio.sleep(0.1)
        if code == 0:
            exc = tasks["replay"].exception()
            if exc is not None:
                printer(f"lfd follow: the replay failed: {exc}")
                code = 2
            else:
                await asyncio.sleep(1.0)  # the last targets reach the arm
    finally:
        for name in ("replay", "operator", "smoother", "mapper", "executor", "sim_bridge"):
            nodes[name].stop()
            if name in tasks:
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(asyncio.shield(tasks[name]), 15.0)
        await asyncio.gather(*tasks.values(), return_exceptions=True)
    return code, nodes, getattr(replay, "play_started", None)


def summarise(opt: FollowOptions, nodes: dict[str, Node], since: float) -> dict[str, Any]:
    """The session's figures (see the module doc)."""
    op: FollowOperator = nodes["operator"]  # type: ignore[assignment]
    played = [m for m in op.mapped if m[0] >= since]
    reasons = Counter(r for _, ok, r, _ in played if not ok)
    data = op.arrays(since)
    return {
        "file": os.fspath(opt.file), "arm": opt.arm, "mirror": opt.mirror,
        "frames_sent": int(getattr(nodes["replay"], "frames_sent", 0)),
        "mapped_frames": len(played), "mapped_ok": sum(ok for _, ok, _, _ in played),
        "not_mapped": dict(reasons.most_common()),
        "follow_goals": op.goals, "follow_ends": op.follow_ends,
        "stopped": op.stopped, "stopped_detail": op.stopped_detail,
        **follow_metrics(data["target_t"], data["target_q"], data["state_t"], data["state_q"],
                         data["cmd_t"], data["cmd_q"]),
    }


def plot_follow(path: str | os.PathLike[str], data: dict[str, np.ndarray], title: str = "") -> str:
    """Target, command and measured angle of S0, S1, E0, E1 against time."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 8), layout="constrained")
    axes = fig.subplots(4, 1, sharex=True)
    for j, ax in enumerate(axes):
        ax.plot(data["target_t"], np.degrees(data["target_q"][:, j]), ".", ms=3, color="0.45",
                label="mapped target")
        ax.plot(data["cmd_t"], np.degrees(data["cmd_q"][:, j]), lw=1.0, color="tab:orange",
                label="command (after safety)")
        ax.plot(data["state_t"], np.degrees(data["state_q"][:, j]), lw=1.4, color="tab:blue",
                label="measured")
        ax.set_ylabel(f"{MAPPED_NAMES[j].upper()} (deg)")
    axes[0].legend(fontsize=8, loc="best")
    axes[-1].set_xlabel("t (s) from the start of the recording")
    if title:
        fig.suptitle(title)
    FigureCanvasAgg(fig)
    fig.savefig(os.fspath(path), dpi=110)
    return os.fspath(path)


# --------------------------------------------------------------------------- command line


def cmd_follow(args: argparse.Namespace) -> int:
    if not Path(args.file).is_file():
        print(f"lfd follow: {args.file}: no such file", file=sys.stderr)
        return 2
    # Read once before anything starts, so a file that cannot be played fails at once.
    from protocol.kinect_csv import read_kinect_csv
    from sim_bridge.skeleton_replay import puppet_positions

    try:
        rec = read_kinect_csv(args.file)
        if rec.n_frames == 0:
            raise ValueError(f"{args.file}: no valid frames ({len(rec.skipped)} lines skipped)")
        puppet_positions(rec, [0.0, 0.0, 0.0])
    except (OSError, ValueError) as err:
        print(f"lfd follow: {err}", file=sys.stderr)
        return 2
    if not 0.0 <= args.lead_in <= 60.0:
        print(f"lfd follow: --lead-in must be in [0, 60] s, got {args.lead_in}", file=sys.stderr)
        return 2
    opt = FollowOptions(file=args.file, arm=args.arm, mirror=args.mirror,
                        lead_in_s=args.lead_in, out=args.out, video=args.video, seed=args.seed)
    Path(opt.out).mkdir(parents=True, exist_ok=True)
    bus = BusConfig(port=args.port)
    print(f"lfd follow: {opt.file} drives the robot's {opt.arm} arm"
          f"{' (mirrored)' if opt.mirror else ''}, bus tcp/127.0.0.1:{args.port}", flush=True)
    try:
        code, nodes, since = run_node(run_session(opt, bus, lambda s: print(s, flush=True)))
    except ValueError as err:  # a recording that cannot be played (no frames, no SpineBase)
        print(f"lfd follow: {err}", file=sys.stderr)
        return 2
    if since is None:
        print("lfd follow: the recording never started playing", file=sys.stderr)
        return code or 1
    summary = summarise(opt, nodes, since)
    out = Path(opt.out)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    plot_follow(out / "follow.png", nodes["operator"].arrays(since),  # type: ignore[attr-defined]
                title=f"{Path(opt.file).name}: robot {opt.arm} arm following")
    print(format_summary(summary), flush=True)
    print(f"lfd follow: wrote {out / 'summary.json'}, {out / 'follow.png'}"
          f"{', ' + str(out / 'follow.mp4') if opt.video else ''}", flush=True)
    return code


def format_summary(s: dict[str, Any]) -> str:
    """A few lines for people."""
    lines = [f"frames sent {s['frames_sent']} (lead-in included); played frames mapped "
             f"{s['mapped_ok']} of {s['mapped_frames']}"]
    for reason, n in s["not_mapped"].items():
        lines.append(f"  not mapped {n}: {reason}")
    if s.get("scored_samples"):
        lines.append(f"commands {s['commands']}, cut short by the safety layer "
                     f"{100 * s.get('limited_share', 0.0):.1f} %")
        lines.append("RMS measured vs target (deg), no lag:        " + "  ".join(
            f"{k.upper()} {v:6.2f}" for k, v in s["rms_deg_no_lag"].items()))
        lines.append(f"RMS measured vs target (deg), lag {s['best_lag_s']:.2f} s:   " + "  ".join(
            f"{k.upper()} {v:6.2f}" for k, v in s["rms_deg_at_best_lag"].items()))
    else:
        lines.append("no joint states scored against targets")
    renewed = [c for c in s["follow_ends"] if c.startswith(("deadman", "timeout"))]
    if renewed:
        lines.append(f"follow goals renewed {len(renewed)}: " + ", ".join(sorted(set(renewed))))
    if s.get("stopped"):
        detail = ", ".join(f"{k} {v:g}" for k, v in s.get("stopped_detail", {}).items())
        lines.append(f"following stopped: {s['stopped']} ({detail}); the arm was held where it "
                     "was")
    return "\n".join(lines)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``follow`` to the ``lfd`` command line."""
    p = subparsers.add_parser(
        "follow", help="a recorded Kinect skeleton drives the simulated robot live",
        description="Play a Kinect v2 CSV recording (the format of data/kinect-gestures) "
                    "through the smoother, the mapper and the executor in follow mode onto "
                    "the simulated Baxter (scene_teach, the recorded person posing the puppet "
                    "across the table), in one process on a loopback Zenoh bus. Prints how "
                    "many frames mapped and how closely the arm followed; writes "
                    "summary.json, follow.png and, with --video, follow.mp4 to --out.")
    p.add_argument("file", help="Kinect CSV recording")
    p.add_argument("--arm", choices=("right", "left"), default="right",
                   help="robot arm that follows (default right)")
    p.add_argument("--mirror", action="store_true",
                   help="the teacher's other arm drives it, as in a mirror")
    p.add_argument("--lead-in", type=float, default=15.0,
                   help="hold the first frame until the arm is on it, at most this long (s)")
    p.add_argument("--out", default="lfd-follow-out", help="output directory")
    p.add_argument("--video", action="store_true", help="film the overview camera to follow.mp4")
    p.add_argument("--seed", type=int, default=1, help="scene seed (default 1)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="bus port on 127.0.0.1")
    p.set_defaults(func=cmd_follow)
