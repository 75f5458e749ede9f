"""The person watching the robot (thesis §5.2.1) as a person at a screen would: its published
gripper position, seen ``reaction`` s late and to about a centimetre. Where the gripper goes
into the table, lags far behind what the person's own motion implies, or ends far from where
it has to be, the person changes what they can change without giving up their own task
(elbow swivel, bow, stance, speed) for the demonstrations that follow; each change is logged
with its cause. Judged coarsely: the person has no model of the robot's kinematics, only
"it moves as I move, about twice as far, facing me"."""

from __future__ import annotations

import math
import re
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sim_bridge.human.body import Person, Stance

if TYPE_CHECKING:
    from sim_bridge.human.teacher import HumanTeacher

RESOLUTION = 0.01  # m, what a person judges on a screen
ROBOT_GAIN = 1.8  # the robot's hand moves about this much further than the person's
FACING = np.diag([-1.0, -1.0, 1.0])  # the robot faces the person: x and y turn round
TABLE_MARGIN = 0.02  # m above the table the gripper must stay
LAG_LIMIT = 0.15  # m between where the robot is and where the person expects it
LAG_FRAMES = 15  # seen this many times in a demonstration before the person reacts
END_LIMIT = 0.05  # m from where the robot's hand has to end

# What the person reads in a refusal (services/learner/feasibility.py's reasons), and what
# they change for it. Measured on the mapped joints (docs/human_teacher.md, "Adapting"):
# standing further back makes the arm reach out over the table (more shoulder flexion, the
# upper arm further from the body's axis: Baxter's S1 leaves its limit, the gripper rises),
# and so does lifting the elbow out (swivel); bowing *less* lowers the robot's gripper, so
# the person does not do that.
STEP_BACK = 0.06  # m, a step away from the table
SWIVEL_UP = math.radians(10)  # the elbow lifted out
SLOW_DOWN = 0.8  # speed factor for "too fast"
MAX_STEP = 0.25  # m the person moves from where they first stood, at most
VERDICT_CAUSES: tuple[tuple[str, re.Pattern[str]], ...] = (
    ("table", re.compile(r"gripper .* (into|over) the table")),
    ("s1_limit", re.compile(r"_s1 at its limit")),
    ("limit", re.compile(r"_(s0|e0|e1|w0|w1|w2) at its limit")),
    ("fast", re.compile(r" moves at .* over the .* limit")),
)


@dataclass(frozen=True)
class Adaptation:
    """One change the person made: when (teacher s), why, and what changed."""

    t: float
    cause: str
    change: str


class FeedbackLog:
    """(t, error) pairs: the robot gripper's distance from where the person expected it."""

    def __init__(self) -> None:
        self._t: list[float] = []
        self._e: list[float] = []

    def append(self, t: float, error: float) -> None:
        self._t.append(t)
        self._e.append(error)

    def __len__(self) -> int:
        return len(self._t)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self._t), np.array(self._e)


class Watcher:
    """What the person sees of the robot and the habits they adapt (off: ``enabled`` False)."""

    def __init__(self, teacher: HumanTeacher, enabled: bool = True,
                 robot_goal: np.ndarray | None = None) -> None:
        self.teacher = teacher
        self.enabled = enabled
        self.person: Person = teacher.person
        self.robot_goal = robot_goal
        self.speed_gain = 1.0
        self.stance_shift = np.zeros(2)
        self.log = FeedbackLog()
        self.adaptations: list[Adaptation] = []
        self._seen: deque[tuple[float, np.ndarray]] = deque()  # (when perceived, position)
        self._hands: deque[tuple[float, int, np.ndarray]] = deque(maxlen=600)
        self._demo_origin: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._lagging: dict[int, int] = {}
        self._adapted: set[tuple[int, str]] = set()
        self._now = 0.0

    def stance(self, nominal: Stance) -> Stance:
        """The nominal stance moved by what the person has learnt so far."""
        xy = np.asarray(nominal.xy) + self.stance_shift
        return Stance((float(xy[0]), float(xy[1])), nominal.yaw, nominal.bow, nominal.knee_bend,
                      nominal.floor_z)

    def observe_person(self, t: float, demo: int, tau: float, hand: np.ndarray) -> None:
        """The person's own hand at ``t`` (they know where it is), and a chance to look."""
        self._now = t
        self._hands.append((t, demo, hand.copy()))
        while self._seen and self._seen[0][0] <= t:
            when, pos = self._seen.popleft()
            self._judge(when, pos)

    def see(self, t: float, position: np.ndarray) -> float:
        """The robot's gripper at ``t``: perceived ``reaction`` s later, to ``RESOLUTION``.
        Returns the gripper's distance from where the person expects it (NaN: no
        expectation yet)."""
        if position.shape != (3,) or not np.isfinite(position).all():
            raise ValueError(f"position must be three finite numbers, got {position!r}")
        coarse = np.round(position / RESOLUTION) * RESOLUTION
        self._seen.append((t + self.person.reaction, coarse))
        return self._expected_error(t, position)

    def _hand_at(self, t: float) -> tuple[int, np.ndarray] | None:
        best = None
        for th, demo, hand in self._hands:
            if th <= t:
                best = (demo, hand)
        return best

    def _expected_error(self, t: float, position: np.ndarray) -> float:
        seen = self._hand_at(t)
        if seen is None or seen[0] < 0:
            return math.nan
        demo, hand = seen
        if demo not in self._demo_origin:
            self._demo_origin[demo] = (hand.copy(), position.copy())
            return 0.0
        hand0, robot0 = self._demo_origin[demo]
        expected = robot0 + ROBOT_GAIN * (FACING @ (hand - hand0))
        error = float(np.linalg.norm(position - expected))
        self.log.append(t, error)
        return error

    def _judge(self, when: float, pos: np.ndarray) -> None:
        if not self.enabled:
            return
        t_robot = when - self.person.reaction
        seen = self._hand_at(t_robot)
        if seen is None or seen[0] < 0:
            return
        demo = seen[0]
        scene = self.teacher.config.scene
        if pos[2] < scene.table_z + TABLE_MARGIN:
            self._adapt(demo, "table", f"gripper at z {pos[2]:+.2f} m, below the table + "
                        f"{TABLE_MARGIN} m", swivel=SWIVEL_UP)
        err = self._expected_error(t_robot, pos) if demo in self._demo_origin else math.nan
        if err > LAG_LIMIT:
            self._lagging[demo] = self._lagging.get(demo, 0) + 1
            if self._lagging[demo] == LAG_FRAMES:
                self._adapt(demo, "lag", f"gripper {err:.2f} m from where it should be",
                            speed=0.85)
        if self.robot_goal is not None:
            plan = self.teacher.plan(demo)
            if t_robot >= plan.t_start + plan.events["release"]:
                off = (self.robot_goal - pos)[:2]
                if float(np.linalg.norm(off)) > END_LIMIT:
                    # Seen facing the robot: its "further left" is the person's right.
                    step = -(off / ROBOT_GAIN) * 0.5
                    self._adapt(demo, "end", f"gripper ends {np.linalg.norm(off):.2f} m off",
                                stance=step)

    def read_verdict(self, t: float, demo: int, reasons: list[str]) -> list[Adaptation]:
        """The learner refused ``demo`` for ``reasons`` (what the screen says): change the
        habits for each cause the person understands, once per cause; a reason they cannot
        read is logged with no change. Returns the adaptations made (none when off)."""
        if not self.enabled:
            return []
        self._now = t
        before = len(self.adaptations)
        forward = np.array([math.cos(self.teacher.config.scene.facing_yaw),
                            math.sin(self.teacher.config.scene.facing_yaw)])
        for reason in reasons:
            cause = next((c for c, pattern in VERDICT_CAUSES if pattern.search(reason)), None)
            key = f"refused:{cause}"
            if cause in ("table", "s1_limit"):
                # The robot's arm hangs too low (its gripper in the table, its shoulder
                # pressed down): reach out from further back, the elbow higher.
                self._adapt(demo, key, reason, swivel=SWIVEL_UP, stance=-STEP_BACK * forward)
            elif cause == "fast":
                self._adapt(demo, key, reason, speed=SLOW_DOWN)
            else:
                self._adapt(demo, key, reason, note="the person sees nothing to change for it")
        return self.adaptations[before:]

    def _adapt(self, demo: int, cause: str, why: str, swivel: float = 0.0, bow: float = 0.0,
               speed: float = 1.0, stance: np.ndarray | None = None, note: str = "") -> None:
        """Change habits once per cause and demonstration, within human bounds."""
        if (demo, cause) in self._adapted:
            return
        self._adapted.add((demo, cause))
        changes = []
        p = self.person
        if swivel:
            new = float(np.clip(p.swivel + swivel, math.radians(0), math.radians(70)))
            changes.append(f"swivel {math.degrees(p.swivel):.0f}->{math.degrees(new):.0f} deg")
            p = p.with_habits(swivel=new)
        if bow:
            new = float(np.clip(p.bow + bow, 0.0, math.radians(30)))
            changes.append(f"bow {math.degrees(p.bow):.0f}->{math.degrees(new):.0f} deg")
            p = p.with_habits(bow=new)
        if speed != 1.0:
            new = float(np.clip(self.speed_gain * speed, 0.5, 1.5))
            changes.append(f"speed x{self.speed_gain:.2f}->x{new:.2f}")
            self.speed_gain = new
        if stance is not None:
            new_shift = np.clip(self.stance_shift + stance, -MAX_STEP, MAX_STEP)
            step = new_shift - self.stance_shift
            self.stance_shift = new_shift
            changes.append(f"stance shifted by ({step[0]:+.2f}, {step[1]:+.2f}) m")
        if note:
            changes.append(note)
        self.person = p
        self.adaptations.append(Adaptation(self._now, f"{cause}: {why}", "; ".join(changes)))
