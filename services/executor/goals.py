"""The executor's goals: :class:`Actions` puts the actions of each compound state together
(follow, pick, place, insert) and runs one goal at a time on a :class:`RobotIO`."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable

import numpy as np

from protocol.messages import ExecutorGoal
from services.executor.actions import ActionFailed, ActionResult, RobotFault, RobotIO
from services.executor.follow import FollowActions
from services.executor.insert import InsertActions
from services.executor.pick import PickActions
from services.executor.place import PlaceActions
from services.executor.settings import ActionSettings


class Actions(FollowActions, PickActions, PlaceActions, InsertActions):
    """Runs goals one at a time on a :class:`RobotIO`; keeps :class:`Memory` between them."""

    def __init__(self, robot: RobotIO, settings: ActionSettings,
                 log: Callable[[str], None] | None = None) -> None:
        super().__init__(robot, settings, log)
        self._table: dict[str, Callable[[dict[str, float]], Awaitable[dict[str, float]]]] = {
            "locate": self.locate, "approach": self.approach, "descend": self.descend,
            "grasp": self.grasp, "lift": self.lift, "transport": self.transport,
            "align": self.align, "insert": self.insert, "release": self.release,
            "retreat": self.retreat, "home": self.home, "hold": self.hold,
        }

    async def run(self, goal: ExecutorGoal, mapped: Callable[[], tuple[np.ndarray, float] | None]
                  | None = None) -> ActionResult:
        """Run one goal to its end; never raises (except cancellation). On any failure the
        arm is held. ``mapped`` gives the latest teach target (q, stamp) for follow mode."""
        r = self.robot
        r.restart_clock()
        t0 = r.now()
        r.peak_press = 0.0
        self.path_taken = ("", "")
        self.path_detail = {}
        wall0 = time.monotonic()
        try:
            while True:  # a fresh joint state before anything moves
                try:
                    await r.tick()
                    break
                except RobotFault:
                    if goal.action != "follow":
                        raise
                    # Follow is a standing goal, often asked for while the robot (bridge)
                    # is still starting: wait for its joint states rather than fault.
            t0 = r.now()
            self._deadline = t0 + goal.timeout_s if goal.timeout_s > 0 else math.inf
            if goal.action == "follow":
                detail = await self.follow(goal, mapped or (lambda: None))
            elif goal.action == "stop":
                r.hold()
                detail = {}
            elif goal.action in self._table:
                detail = await self._table[goal.action](goal.params)
            else:
                raise ActionFailed(f"unsupported action {goal.action!r}")
            success, cause = True, ""
        except ActionFailed as err:
            r.hold()
            success, cause, detail = False, err.cause, err.detail
        except RobotFault as err:
            r.hold()
            success, cause, detail = False, f"fault: {err}", {}
        except asyncio.CancelledError:
            r.hold()
            raise
        detail = {**self.path_detail, **detail}
        detail.setdefault("duration_s", round(r.now() - t0, 4))
        detail.setdefault("wall_s", round(time.monotonic() - wall0, 4))
        detail.setdefault("peak_force_n", round(r.peak_press, 3))
        path, path_reason = self.path_taken
        return ActionResult(success, cause, detail, path, path_reason)

    async def home(self, params: dict[str, float]) -> dict[str, float]:
        """Min-jerk joint move to the home posture."""
        return {"move_s": round(await self.move_joints(self.home_q), 3)}

    async def hold(self, params: dict[str, float]) -> dict[str, float]:
        """Hold still for a while (the seated dwell, or a standing hold), reporting the force."""
        await self._wait(params.get("duration_s", self.s.hold_dwell_s))
        return {"force_n": round(self.robot.press_force(), 3)}


__all__ = ["Actions"]
