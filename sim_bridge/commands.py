"""What the sim bridge accepts from the bus: joint and gripper commands checked against the
key's arm and Baxter's limits (a refusal is a :class:`CommandRefused`, which the node
publishes as a Fault and holds the arm for), and puppet points renamed for
``Simulator.pose_puppet``. Pure: no Zenoh, no MuJoCo."""

from __future__ import annotations

import re

import numpy as np

from protocol import baxter
from protocol.messages import GripperCommand, JointCommand, PuppetState
from sim_bridge.robot import PAD_GAP_OPEN


class CommandRefused(ValueError):
    """A command the bridge will not execute: ``code`` for machines, the text for people,
    ``hold`` the arm that stops because of it (None when the key names no arm)."""

    def __init__(self, code: str, message: str, hold: str | None) -> None:
        super().__init__(message)
        self.code = code
        self.hold = hold


def _check_arm(kind: str, key_arm: str, msg_arm: str) -> str:
    if key_arm not in baxter.ARMS:
        raise CommandRefused("wrong_arm", f"{kind} on a key for arm {key_arm!r}: "
                             f"Baxter's arms are {', '.join(baxter.ARMS)}", None)
    if msg_arm != key_arm:
        raise CommandRefused("wrong_arm", f"{kind} for arm {msg_arm!r} sent on the "
                             f"{key_arm} arm's key", key_arm)
    return key_arm


def check_joint_command(key_arm: str, msg: JointCommand, tolerance: float = 1e-3) -> np.ndarray:
    """The seven goal angles of a valid command, in ``baxter.arm_joint_names`` order; raises
    :class:`CommandRefused` for a wrong arm, wrong joint names or goals beyond the limits
    (by more than ``tolerance`` rad; within it they are clamped later). NaN and inf never
    get here: such a payload does not decode. ``velocities`` are not used: the simulator
    derives a streamed goal's velocity from successive commands."""
    arm = _check_arm("JointCommand", key_arm, msg.arm)
    want = baxter.arm_joint_names(arm)
    if sorted(msg.names) != sorted(want):
        unknown = [n for n in msg.names if n not in want]
        missing = [n for n in want if n not in msg.names]
        dup = sorted({n for n in msg.names if msg.names.count(n) > 1})
        parts = [f"unknown {unknown}" if unknown else "", f"missing {missing}" if missing else "",
                 f"repeated {dup}" if dup else ""]
        raise CommandRefused("bad_joint_names", f"JointCommand for the {arm} arm needs exactly "
                             f"{list(want)}: " + ", ".join(p for p in parts if p), arm)
    given = msg.positions.numpy().astype(float)
    q = given[[msg.names.index(n) for n in want]]
    bad = (q < baxter.LOWER - tolerance) | (q > baxter.UPPER + tolerance)
    if bad.any():
        which = ", ".join(f"{want[i]}={q[i]:.4f} outside [{baxter.LOWER[i]:.4f}, "
                          f"{baxter.UPPER[i]:.4f}]" for i in np.flatnonzero(bad))
        raise CommandRefused("beyond_limits", f"JointCommand beyond the joint limits: {which}", arm)
    return q


def check_gripper_command(key_arm: str, msg: GripperCommand) -> tuple[str, str, float]:
    """(arm, verb, opening) of a valid gripper command; an opening (pad gap, m) beyond
    [0, fully open + 5 mm] is refused (within it, the fingers stop at their ends)."""
    arm = _check_arm("GripperCommand", key_arm, msg.arm)
    if msg.command == "position" and not 0.0 <= msg.position <= PAD_GAP_OPEN + 0.005:
        raise CommandRefused("beyond_limits", f"gripper opening {msg.position:.4f} m outside "
                             f"[0, {PAD_GAP_OPEN:.3f}] m", arm)
    return arm, msg.command, float(msg.position)


def puppet_points(msg: PuppetState) -> dict[str, np.ndarray]:
    """Puppet points by ``Simulator.pose_puppet`` name; Kinect names (``HandLeft``) become
    snake case (``hand_left``)."""
    pts = msg.points.numpy()
    return {re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", n).lower(): pts[i]
            for i, n in enumerate(msg.names)}
