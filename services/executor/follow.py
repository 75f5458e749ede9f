"""Follow mode: teach targets forwarded through the safety layer, one step per joint state.

The mapper's targets (q, stamp) arrive through a callable; :class:`Follower` steps once per
joint state (on the robot's state hook where it has one: the node runs it on the receiving
thread as the state is taken), catching up slowly with a distant target, keeping the
gripper above the table and holding when the targets go stale (the deadman).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable

import numpy as np

from protocol.messages import ExecutorGoal
from services.executor.actions import ActionFailed, ActionsBase, RobotFault
from services.executor.safety import TABLE_NEAR_M, needs_catch_up


class Follower:
    """One follow goal, stepped once per joint state (see :meth:`FollowActions.follow`)."""

    def __init__(self, actions: ActionsBase, goal: ExecutorGoal,
                 mapped: Callable[[], tuple[np.ndarray, float] | None]) -> None:
        self.actions = actions
        self.goal = goal
        self.mapped = mapped
        self.t_start = actions.robot.now()
        self.started = False
        self.sent = 0
        self.sent_stamp = -math.inf  # stamp of the newest target forwarded
        # Until the arm has once come within follow_engage_rad of the targets (a teacher who
        # is elsewhere, a restarted executor) it closes the gap at a fraction of the speed.
        self.caught_up = False
        self.t_caught_up = math.nan
        self.stepped = False  # the state hook has stepped (the robot runs it)
        self.state_used = True  # a command went out on the latest joint state
        self.failure: Exception | None = None  # why a step ended the goal
        self.last_step_wall = time.monotonic()  # when the hook last stepped
        self._ended: asyncio.Future[None] | None = None  # set by a failed step, once watched

    def on_state(self) -> None:
        """The robot's state hook: one step; a failure is kept for the coroutine to raise."""
        if self.failure is not None:
            return
        self.stepped = True
        self.last_step_wall = time.monotonic()
        self.state_used = False
        self._step_or_fail()

    def on_target(self) -> None:
        """A new target: step now if the latest state has not carried a command. Its time
        is the state's, so the rate limit counts from the command before (at an earlier
        state) and is, if anything, stricter than at the next state."""
        if self.failure is None and self.stepped and not self.state_used:
            self._step_or_fail()

    def _step_or_fail(self) -> None:
        try:
            self.step()
        except Exception as err:  # noqa: BLE001 (raised again by the follow coroutine)
            self.failure = err
            if self._ended is not None and not self._ended.done():
                self._ended.set_result(None)

    async def watch(self, timeout_s: float, lost: Callable[[], Exception]) -> None:
        """While the hook steps: return never; raise the failure of a step, or ``lost()``
        when no state came for ``timeout_s`` of wall time."""
        self._ended = asyncio.get_running_loop().create_future()
        while self.failure is None:
            remaining = self.last_step_wall + timeout_s - time.monotonic()
            if remaining <= 0:
                # A starved process wakes up with its timer and the states that did arrive in
                # the same batch of callbacks: let those run before calling it a loss.
                for _ in range(3):
                    await asyncio.sleep(0)
                if self.failure is None and time.monotonic() - self.last_step_wall >= timeout_s:
                    raise lost()
                continue
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(remaining):
                    await asyncio.shield(self._ended)
        raise self.failure

    def _near(self, q: np.ndarray | None, other: np.ndarray | None) -> bool:
        """S0-E1 of ``q`` and ``other`` within ``follow_engage_rad`` (False if either is
        missing)."""
        return (q is not None and other is not None
                and not needs_catch_up(q[:4], other[:4], self.actions.s.follow_engage_rad))

    def _mark_caught_up(self) -> None:
        self.caught_up = True
        self.t_caught_up = self.actions.robot.now() - self.t_start

    def step(self) -> None:
        """Every joint state (100 Hz), not every command tick: a fresh target goes out on the
        first state after it arrives (the teacher sees the robot 0-10 ms sooner); without
        one, commands (holds) keep the tick rate."""
        a = self.actions
        r, s = a.robot, a.s
        a._check_state()
        latest = self.mapped()
        fresh = latest is not None and latest[1] > self.sent_stamp
        if not fresh:
            now = r.now()
            if now < r.next_tick_due():
                return
            last, sent_at = r.last_command, r.safety.last_sent_stamp
            exact = last is not None and not last.held and not last.clamped.any()
            if (exact and sent_at is not None and latest is not None
                    and now - latest[1] <= s.deadman_s and now - sent_at < s.follow_keepalive_s):
                # The arm already has this very target, not limited: repeating it moves
                # nothing, and it would use up the state that the next fresh target (due
                # within a frame) could go out on at once. Staleness is still checked at
                # every tick, and a limited target is still repeated at the tick rate.
                return
        r.mark_tick()
        self.state_used = True  # whatever follows sends (a hold or the target) or fails
        if latest is None or r.now() - latest[1] > s.deadman_s:
            if self.started:
                age = math.inf if latest is None else r.now() - latest[1]
                r.hold()
                raise ActionFailed("deadman: teach targets stale",
                                   {"age_s": round(age, 4), "commands": self.sent,
                                    "caught_up_s": round(self.t_caught_up, 3)})
            if self.goal.timeout_s > 0 and r.now() - self.t_start > self.goal.timeout_s:
                raise ActionFailed("timeout", {"waited_s": round(r.now() - self.t_start, 3)})
            r.hold()
            return
        self.started = True
        q, stamp = latest
        meas = r.joints()
        # The shoulder and elbow (S0-E1) sweep the arm; the wrist alone turns at full speed
        # (the teacher's lead-in holds still while the mapper's fixed wrist is set). Caught up
        # when the arm is near the target, or when this goal's own commands are: an arm held
        # off its target by contact (a teacher's pose that reaches into the table) would
        # otherwise stay at the catch-up speed for the whole demonstration.
        prev = r.last_command
        if not self.caught_up and (
                self._near(q, meas)
                or (self.sent and prev is not None and self._near(q, prev.positions_sent))):
            self._mark_caught_up()
        fraction = 1.0 if self.caught_up else s.follow_catch_up_fraction
        if prev is not None and prev.table_margin < TABLE_NEAR_M:
            fraction *= s.follow_near_table_fraction
        cmd = r.send(q, stamp, fraction, above_table=True)
        if (not self.caught_up and any(why.startswith("table:") for why in cmd.reasons)
                and self._near(cmd.positions_sent, meas)):
            # The table guard keeps the arm from the target: it is as near as it may come.
            self._mark_caught_up()
        self.sent += 1
        self.sent_stamp = stamp
        if cmd.held:
            # The safety layer refused the target (non-finite, wrong shape, clock jump): a
            # fault, so stop following rather than wait for a better one.
            raise ActionFailed(f"target refused: {'; '.join(cmd.reasons)}",
                               {"commands": self.sent})


class FollowActions(ActionsBase):
    """The follow goal (a standing goal while teaching)."""

    _follower: Follower | None = None  # the running follow goal's stepper

    async def follow(self, goal: ExecutorGoal,
                     mapped: Callable[[], tuple[np.ndarray, float] | None]) -> dict[str, float]:
        """Forward teach targets through safety until cancelled. The goal's timeout bounds the
        wait for the first fresh target only (teaching lasts as long as it lasts). Once
        following, a stale target holds the arm and ends the goal: a fault, not resumed alone.

        Each joint state is one :meth:`Follower.step`. A robot that runs its state hook (the
        node: on the receiving thread, as the state is taken) steps it there; this coroutine
        then only watches for the end, a failed step or joint states lost, and the loop is
        not woken per state. For a robot without the hook it steps here, per state."""
        r = self.robot
        self._deadline = math.inf
        follower = Follower(self, goal, mapped)
        r.state_hook = follower.on_state
        self._follower = follower
        try:
            while True:
                try:
                    if follower.stepped:
                        await follower.watch(r.settings.state_timeout_s, r.states_lost)
                    await r.wait_state()
                except RobotFault:
                    if follower.started:
                        raise  # states lost while following: a fault
                    # A follow asked for before the robot publishes (or one that went before
                    # the teacher came): wait for it.
                    follower.stepped = False
                    continue
                if follower.failure is not None:
                    raise follower.failure
                if not follower.stepped:
                    follower.step()
        finally:
            r.state_hook = None
            self._follower = None

    def target_arrived(self) -> None:
        """A new teach target is in (call where it was stored, as for the state hook): a
        follow goal whose robot runs the state hook sends it now if the latest joint state
        has not been used for a command yet, rather than on the next state (0-10 ms
        later)."""
        follower = self._follower
        if follower is not None:
            follower.on_target()


__all__ = ["FollowActions", "Follower"]
