"""Placing A on B (the task's reproduce/place states and what follows the press): carry A
above B (the learned trajectory, or a min-jerk joint move, the result saying which and
why), align it from the perceived A-B offset, release it and retreat."""

from __future__ import annotations

import asyncio
import math

import numpy as np

from protocol import kinematics
from protocol.messages import ObjectDetection, Trajectory
from services.executor import clearance, ik, motions, skill_plan, world
from services.executor.actions import PREMOVE_TOL, A, ActionFailed, ActionsBase, B, mm

# The transport paths (ActionResult.path) and the reasons given for them (path_reason).
LEARNED, MIN_JERK = "learned", "min_jerk"
LEARNED_REASON = "learned (joint): trajectory received"  # plus the planner's note when it slowed it
TP_REASON = "learned (tp): hand path reproduced for this layout"  # plus the planner's note
TP_UNAVAILABLE = "tp skill unavailable"  # plus why; the joint skill runs instead
OUT_OF_RANGE = "out of the demonstrated range"  # plus what lies outside it, and by how much
NO_TRAJECTORY = "no learned trajectory received"
BASELINE_REASON = "min-jerk baseline (transport = min_jerk): the learned skill not used"
REFUSED = "learned trajectory refused"  # plus the planner's or the world check's reason
OVER_THE_TOP = "over_the_top"  # both refused: up, across and down (transport's last resort)
MIN_JERK_REFUSED = "min-jerk move refused"  # plus the world check's reason
RAISED = "raised"  # "raised N mm over the obstacle to keep the demonstrated M mm clearance"
NOT_RAISED = "not raised"  # plus the clearance it keeps instead and why the raise failed


class PlaceActions(ActionsBase):
    """transport, align, release, retreat."""

    def _above_b_tcp(self, b: ObjectDetection, gap: float) -> np.ndarray:
        """TCP that puts A's underside ``gap`` above B's stud tops (A assumed centred)."""
        s = self.s
        a_centre = self._block_z(b) + s.block_height + s.stud_height + gap
        return np.array([b.position[0], b.position[1], a_centre + s.grasp_offset_z])

    def _place_yaw(self, b: ObjectDetection) -> float:
        """Hand yaw that turns the held A parallel to B, the short way from now."""
        return ik.symmetric_yaw(b.yaw - self.memory.yaw_in_hand, self.robot.hand_yaw())

    async def transport(self, params: dict[str, float]) -> dict[str, float]:
        """Carry A above B: the learned trajectory retargeted from the actual post-grasp joints
        to the IK solution above B, or a min-jerk joint move when there is none to use (none
        received, one without this arm's joints, or one the planner or the world check
        refused), or, when that would touch something too, a path over the top. Each is
        checked against the world model before it runs. The result's ``path`` says which ran
        ("learned", "min_jerk" or "over_the_top") and ``path_reason`` why; the detail has the
        path's ``min_clearance_mm`` and what was refused (``learned_refused``,
        ``min_jerk_refused`` and their clearances). A learned plan that passes over an
        obstacle lower than the demonstrations did is raised there first
        (:meth:`_keep_demo_clearance`, ``keep_demo_clearance``)."""
        r = self.robot
        # B as located, before the arm came into the camera's view (it may hide part of B).
        b = self.memory.b or self._refresh(B)
        self.memory.b = b
        yaw = self._place_yaw(b)
        goal_tcp = self._above_b_tcp(b, self.s.place_clearance)
        goal_tcp[:2] -= self._a_offset(yaw)  # so that A, not the TCP, ends over B
        self.memory.place_xy = goal_tcp[:2].copy()
        q_now = r.q()
        q_goal = self._solve(goal_tcp, yaw, seed=q_now)
        detail: dict[str, float] = {"used_learned_trajectory": 0.0}
        traj = r.trajectory()
        chosen: tuple[str, str, np.ndarray, np.ndarray, world.PlanCheck] | None = None
        if self.s.transport == MIN_JERK:
            chosen = await self._baseline(q_now, q_goal, detail)
        else:
            plan, why = await self._learned_plan(traj, q_now, q_goal, yaw)
            if plan is not None and traj is not None:
                check = await self.check_path(plan.q, plan.times)
                if check.ok:
                    plan, why, check = await self._keep_demo_clearance(traj, plan, why, check,
                                                                       detail)
                    chosen = (LEARNED, why, plan.times, plan.q, check)
                    detail["used_learned_trajectory"] = 1.0
                    learned_s = float(traj.times.numpy()[-1] - traj.times.numpy()[0])
                    detail["learned_s"] = round(learned_s, 3)
                else:
                    # (logged with the fallback that replaces it: _transport_fallback)
                    why = f"{REFUSED}: {check.reason}; the refused plan: {why}"
                    detail["learned_clearance_mm"] = check.min_clearance_mm
            if chosen is None:
                if why.startswith(REFUSED):
                    detail["learned_refused"] = 1.0
                chosen = await self._transport_fallback(why, q_now, q_goal, goal_tcp, yaw,
                                                        detail)
        path, why, times, q, check = chosen
        self.path_taken = (path, why)
        detail["min_clearance_mm"] = check.min_clearance_mm
        # Plans are sampled by time; the learned one starts at the grasp configuration.
        if np.abs(q[0] - r.q()).max() > PREMOVE_TOL:
            await self.move_joints(q[0], what="move to the transport's start")
        await self._run_plan(times, q, checked=True)
        detail["move_s"] = round(float(times[-1]), 3)
        hand = kinematics.fk_hand(self.s.arm, q)[:, :3, 3]  # the TCP is this, tcp_offset down
        detail["path_length_mm"] = mm(float(np.linalg.norm(np.diff(hand, axis=0), axis=1).sum()))
        if path == LEARNED:
            # Lowest point of A on the way, over B's stud tops (a path that sags is reported).
            detail["min_tcp_z"] = round(float(hand[:, 2].min()) - self.s.tcp_offset, 4)
        self._check_holding("during transport")
        detail["tcp_error_mm"] = mm(float(np.linalg.norm(r.tcp() - goal_tcp)))
        return detail

    async def _keep_demo_clearance(
            self, traj: Trajectory, plan: motions.Plan, why: str, check: world.PlanCheck,
            detail: dict[str, float]) -> tuple[motions.Plan, str, world.PlanCheck]:
        """The learned plan (already clear by the world check) kept at least the
        demonstrations' clearance (``traj.demo_clearance_m``) above the obstacles it passes
        over: raised there (clearance.raise_plan) and checked again; the plan, its reason
        and its check to run. The detail gets the plan's least height over an obstacle
        (``obstacle_clearance_mm``, of the plan that runs), ``demo_clearance_mm`` and, when
        it was too low, ``raised_mm`` (0 when the raise failed: ``clearance_raise_failed``,
        the unraised plan runs and the reason and the log say so)."""
        s = self.s
        obstacles = tuple(b for b in self.plan_world().boxes if b.name in s.obstacle_sizes)
        if not obstacles:
            return plan, why, check
        body = self.plan_body()
        over = await asyncio.to_thread(world.overpass, s.arm, plan.q, world.World(obstacles),
                                       body)
        least = float(over.least().min())
        if not math.isfinite(least):  # it passes over none of them
            return plan, why, check
        detail["obstacle_clearance_mm"] = mm(least)
        demo = traj.demo_clearance_m
        if demo is None or not s.keep_demo_clearance:
            return plan, why, check
        detail["demo_clearance_mm"] = mm(demo)
        raises = clearance.raises_needed(over, [b.name for b in obstacles], demo,
                                         s.max_clearance_raise_m)
        if not raises:
            return plan, why, check
        worst = min(raises, key=lambda r: r.clearance)
        top = max(r.height for r in raises)
        detail["learned_obstacle_clearance_mm"] = mm(worst.clearance)
        low = (f"{worst.clearance * 1e3:.0f} mm over the {worst.obstacle}, under the "
               f"demonstrated {demo * 1e3:.0f} mm")
        raised = await asyncio.to_thread(clearance.raise_plan, s.arm, plan.times, plan.q,
                                         raises, speed_fraction=self._joint_speed_fraction())
        raised_check = await self.check_path(raised.q, raised.times) if raised.ok else None
        if raised_check is None or not raised_check.ok:
            failure = raised.reason if raised_check is None else (
                f"the world check refused the raised plan: {raised_check.reason}")
            note = f"{NOT_RAISED} ({low}): {failure}"
            detail["raised_mm"] = 0.0
            detail["clearance_raise_failed"] = 1.0
            self.log(f"transport: {note}; the learned plan runs unraised")
            return plan, f"{why}; {note}", check
        after = await asyncio.to_thread(world.overpass, s.arm, raised.q,
                                        world.World(obstacles), body)
        kept = float(after.least().min())
        detail["obstacle_clearance_mm"] = mm(kept)
        detail["raised_mm"] = mm(top)
        note = f"{RAISED} {top * 1e3:.0f} mm over the {worst.obstacle} "
        if any(r.capped for r in raises):
            detail["raise_capped"] = 1.0
            note += (f"(capped by max_clearance_raise_m): {kept * 1e3:.0f} mm over it, short of "
                     f"the demonstrated {demo * 1e3:.0f} mm clearance")
        else:
            note += f"to keep the demonstrated {demo * 1e3:.0f} mm clearance"
        note += f" (it passed {worst.clearance * 1e3:.0f} mm over it)"
        if raised.reason:
            note += f"; {raised.reason}"
        self.log(f"transport: {note}")
        return raised, f"{why}; {note}", raised_check

    async def _baseline(self, q_now: np.ndarray, q_goal: np.ndarray, detail: dict[str, float]
                        ) -> tuple[str, str, np.ndarray, np.ndarray, world.PlanCheck]:
        """``transport = "min_jerk"``: the eval's baseline, a min-jerk joint move whatever was
        learned. Its world check is reported (reason, ``min_clearance_mm``,
        ``baseline_would_touch``) but not enforced: the baseline measures what a carry
        without the demonstration would hit."""
        times, q = self.min_jerk_plan(q_now, q_goal)
        check = await self.check_path(q, times)
        why = BASELINE_REASON
        if not check.ok:
            why += f"; the world check would refuse it (not enforced): {check.reason}"
            detail["baseline_would_touch"] = 1.0
        self.log(f"transport: {why}")
        return MIN_JERK, why, times, q, check

    async def _transport_fallback(
            self, why: str, q_now: np.ndarray, q_goal: np.ndarray, goal_tcp: np.ndarray,
            yaw: float, detail: dict[str, float],
    ) -> tuple[str, str, np.ndarray, np.ndarray, world.PlanCheck]:
        """The carry when the learned one is not used (``why``): a min-jerk joint move, else
        over the top; each checked, each refusal logged and added to the reason and
        ``detail``. Raises ActionFailed when neither is clear."""
        times, q = self.min_jerk_plan(q_now, q_goal)
        check = await self.check_path(q, times)
        if check.ok:
            self.log(f"transport: {why}; a min-jerk joint move instead")
            return MIN_JERK, why, times, q, check
        why = f"{why}; {MIN_JERK_REFUSED}: {check.reason}"
        detail["min_jerk_refused"] = 1.0
        detail["min_jerk_clearance_mm"] = check.min_clearance_mm
        z, over = await self._over_the_top(q_now, goal_tcp, yaw)
        detail["over_the_top_z"] = round(z, 4)
        if isinstance(over, str):
            self.log(f"transport: {why}; over the top unreachable: {over}")
            raise ActionFailed(f"transport refused: {why}; over the top unreachable: {over}",
                               detail)
        times, q = over
        check = await self.check_path(q, times)
        if not check.ok:
            self.log(f"transport: {why}; over the top refused too: {check.reason}")
            detail["over_the_top_clearance_mm"] = check.min_clearance_mm
            raise ActionFailed(f"transport refused: {why}; over the top refused: "
                               f"{check.reason}", detail)
        lift = f"{z - self.s.table_z:.3f} m above the table"
        self.log(f"transport: {why}; over the top ({lift}) instead")
        return OVER_THE_TOP, f"{why}; over the top ({lift})", times, q, check

    async def _over_the_top(self, q_now: np.ndarray, goal_tcp: np.ndarray, yaw: float
                            ) -> tuple[float, tuple[np.ndarray, np.ndarray] | str]:
        """Straight up to the TCP height ``z`` at which the lowest point of the gripper (or
        held block) is over_top_clearance above every box, across above the goal (turning
        to ``yaw`` first), and down onto it: ``z`` and the plan's times and joints, or why
        it cannot be planned."""
        r, s = self.robot, self.s
        top = self.plan_world().highest_top()
        z = max(top + s.over_top_clearance + self.plan_body().reach_below(s.tcp_offset),
                float(r.tcp(q_now)[2]), float(goal_tcp[2]))
        start = r.tcp(q_now)
        corners = [start, np.array([start[0], start[1], z]), np.array([goal_tcp[0], goal_tcp[1], z]),
                   np.asarray(goal_tcp, dtype=float)]
        yaws = [r.hand_yaw(q_now), yaw, yaw]
        off = np.array([0.0, 0.0, s.tcp_offset])
        pieces: list[tuple[np.ndarray, np.ndarray]] = []
        q_at = q_now
        for p0, p1, line_yaw in zip(corners[:-1], corners[1:], yaws, strict=True):
            line = await asyncio.to_thread(
                motions.cartesian_line, s.arm, q_at, p0 + off, p1 + off, line_yaw,
                s.line_speed, r.period, speed_fraction=self._joint_speed_fraction())
            if not line.ok:
                return z, line.reason
            if np.abs(line.q[0] - q_at).max() > PREMOVE_TOL:  # the turn to the new yaw
                pieces.append(self.min_jerk_plan(q_at, line.q[0]))
            pieces.append((line.times, line.q))
            q_at = line.q[-1]
        times, q = [], []
        t0 = 0.0
        for t, qq in pieces:  # each piece starts and ends at rest: run them back to back
            times.append(t + t0)
            q.append(qq)
            t0 += float(t[-1]) + r.period
        return z, (np.concatenate(times), np.concatenate(q))

    async def _learned_plan(self, traj: Trajectory | None, q_now: np.ndarray,
                            q_goal: np.ndarray, yaw: float) -> tuple[motions.Plan | None, str]:
        """The carry planned from the learned skill and why it is used (the reason names the
        skill: "learned (tp)" or "learned (joint)"), or None and why not.

        The layout (the hand at the grasp -> the hand goal above B) is checked first against
        the range the demonstrations covered: outside it, the reason, the log and the
        detail (``out_of_range``) say so, and with ``out_of_range = "refuse"`` the transport
        fails before anything moves. With ``skill_kind = "tp"`` the learner's hand path for
        this layout is asked for and turned into joints (skill_plan.tp_plan); when that
        fails the joint skill runs instead, and the reason says why."""
        if traj is None:
            return None, NO_TRAJECTORY
        grasp, place = self._layout_hands(q_now, q_goal)
        notes = self._range_notes(traj, grasp, place)
        if self.s.skill_kind == "tp":
            tp, why = await self._tp_plan(traj.skill, grasp, place, q_now, q_goal, yaw)
            if tp is not None:
                return tp, TP_REASON + (f"; {why}" if why else "") + notes
            self.log(f"transport: {TP_UNAVAILABLE}: {why}; joint skill instead")
            notes = f"; {TP_UNAVAILABLE}: {why}; joint skill instead{notes}"
        learned, missing = self._arm4(traj)
        if learned is None:
            return None, missing + notes
        times = traj.times.numpy().astype(float)
        plan = await asyncio.to_thread(
            motions.transport_plan, self.s.arm, learned, times, q_now, q_goal, yaw,
            speed_fraction=self._joint_speed_fraction())
        if not plan.ok:
            return None, f"{REFUSED}: {plan.reason}{notes}"
        return plan, LEARNED_REASON + (f"; {plan.reason}" if plan.reason else "") + notes

    def _layout_hands(self, q_now: np.ndarray, q_goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The layout as the demonstrations saw it: the hand at the grasp (over A as located,
        at the grasp height; without A, below the hand by lift_height) and the hand goal
        above B, base frame."""
        s, a = self.s, self.memory.a
        hand = kinematics.fk_hand(s.arm, np.stack([q_now, q_goal]))[:, :3, 3]
        grasp = hand[0] - np.array([0.0, 0.0, s.lift_height])
        if a is not None:
            grasp = np.array([a.position[0], a.position[1],
                              self._block_z(a) + s.grasp_offset_z + s.tcp_offset])
        return grasp, hand[1]

    def _range_notes(self, traj: Trajectory, grasp: np.ndarray, place: np.ndarray) -> str:
        """The layout against the trajectory's demonstrated range: figures into the result's
        detail, "" when inside (or no range known), else the reason's note; raises
        ActionFailed (nothing moved) when out of range and told to refuse."""
        if traj.demo_range is None:
            return ""
        check = skill_plan.check_range(traj.demo_range, grasp, place, self.s.range_margin_m,
                                       math.radians(self.s.range_margin_deg))
        self.path_detail.update(check.figures)
        if check.inside:
            return ""
        if self.s.out_of_range == "refuse":
            self.log(f"transport refused: {OUT_OF_RANGE}: {check.reason}")
            raise ActionFailed(f"transport refused: {OUT_OF_RANGE}: {check.reason}",
                               dict(check.figures))
        self.log(f"transport: {OUT_OF_RANGE}: {check.reason}; proceeding")
        return f"; {OUT_OF_RANGE}: {check.reason}"

    async def _tp_plan(self, skill: str, grasp: np.ndarray, place: np.ndarray,
                       q_now: np.ndarray, q_goal: np.ndarray,
                       yaw: float) -> tuple[motions.Plan | None, str]:
        """The carry along the learner's TP hand path for this layout (the query waits up to
        skill_query_timeout_s, the arm holding its last command meanwhile, as it does while
        any plan is computed), or None and why not."""
        d = place[:2] - grasp[:2]
        if float(np.hypot(*d)) < 1e-3:
            return None, "grasp and place are within 1 mm in xy: no direction for the frames"
        direction = math.atan2(float(d[1]), float(d[0]))
        timeout = self.s.skill_query_timeout_s
        reply = await self.robot.reproduce_skill(
            skill, skill_plan.layout_parameters(grasp, place, direction), timeout)
        path = skill_plan.reply_path(reply, self.s.arm)
        if isinstance(path, str):
            if reply is None:
                return None, (f"no reply from the learner to the reproduce query of skill "
                              f"{skill!r} within {timeout:g} s")
            return None, path
        plan = await asyncio.to_thread(
            skill_plan.tp_plan, self.s.arm, path[0], path[1], q_now, q_goal, yaw,
            speed_fraction=self._joint_speed_fraction())
        return (plan, plan.reason) if plan.ok else (None, plan.reason)

    def _arm4(self, traj: Trajectory) -> tuple[np.ndarray | None, str]:
        """The learned S0, S1, E0, E1 of this arm (T, 4), or None and what is missing."""
        arm = self.s.arm
        if traj.arm != arm:
            return None, f"trajectory is for the {traj.arm} arm, not the {arm}"
        names = [f"{arm}_{j}" for j in ("s0", "s1", "e0", "e1")]
        missing = [n for n in names if n not in traj.joint_names]
        if missing:
            return None, f"trajectory lacks {', '.join(missing)}"
        cols = [traj.joint_names.index(n) for n in names]
        return traj.means.numpy()[:, cols].astype(float), ""

    async def _held_a_xy(self, yaw: float) -> tuple[np.ndarray, bool]:
        """A's xy while held: a new detection within align_detection_gate of where the grasp
        says it is, else that estimate (the gripper hides much of a held block from the head
        camera, and the red arm around it can pass for it)."""
        r = self.robot
        t_end = r.now() + self.s.align_wait_s
        since = r.now()
        while True:
            await self._tick()
            r.hold()
            # From the arm as it is now (it settles while we wait), not as the move ended.
            estimate = r.tcp()[:2] + self._a_offset(yaw)
            det = self._fresh(since).get(A)
            if det is not None:
                xy = np.asarray(det.position[:2], dtype=float)
                z_est = r.tcp()[2] - self.s.grasp_offset_z
                if (np.linalg.norm(xy - estimate) <= self.s.align_detection_gate
                        and abs(det.position[2] - z_est) <= self.s.detection_z_tolerance):
                    return xy, True
            if r.now() > t_end:
                return estimate, False

    async def _b_xy(self) -> np.ndarray:
        b = self.memory.b or self._refresh(B)
        if self.s.align_fresh_b:
            fresh = self._fresh(self.robot.now()).get(B)
            if self._on_table(fresh):
                assert fresh is not None
                return np.asarray(fresh.position[:2], dtype=float)
        return np.asarray(b.position[:2], dtype=float)

    async def align(self, params: dict[str, float]) -> dict[str, float]:
        """Correct the last centimetres from the perceived A (in the hand) - B offset, and go
        down to just above B's studs."""
        r = self.robot
        b_mem = self.memory.b or self._refresh(B)
        yaw = self._place_yaw(b_mem)
        target = self._above_b_tcp(b_mem, self.s.pre_insert_gap)
        # Correct from where transport aimed, not from where the arm happens to be.
        target[:2] = (self.memory.place_xy if self.memory.place_xy is not None
                      else r.tcp()[:2])
        first = None
        residual = math.nan
        total = np.zeros(2)
        seen = 0
        for k in range(self.s.align_iterations + 1):
            a_xy, a_seen = await self._held_a_xy(yaw)
            seen += a_seen
            b_xy = await self._b_xy()
            residual = float(np.linalg.norm(b_xy - a_xy))
            if first is None:
                first = residual
            if residual <= self.s.align_tolerance or k == self.s.align_iterations:
                break  # aligned, or the last round only measures what is left
            corr = motions.align_correction(a_xy, b_xy, target,
                                            max_correction=self.s.align_max_correction)
            if not corr.ok:
                raise ActionFailed(f"alignment refused: {corr.reason}",
                                   {"alignment_error_mm": mm(residual)})
            target = corr.target
            total += corr.offset
            await self.line_to(target, yaw, self.s.fine_speed)
        # Down to the pre-insert height at the corrected xy (if the loop did not go there).
        if np.linalg.norm(r.tcp() - target) > 5e-4:
            await self.line_to(target, yaw, self.s.fine_speed)
        self.memory.insert_xy = target[:2].copy()
        return {"alignment_error_mm": mm(residual), "initial_offset_mm": mm(first or 0.0),
                "correction_x_mm": mm(total[0]), "correction_y_mm": mm(total[1]),
                "a_detections": float(seen)}

    async def release(self, params: dict[str, float]) -> dict[str, float]:
        """Open the gripper (a ramp of the opening, like the close: snapping the fingers off a
        pressed-in block kicks the wrist) and wait for the fingers."""
        r = self.robot
        start = r.opening() if math.isfinite(r.opening()) else 0.0
        end = max(self.s.grasp_max_opening, start)
        t0 = r.now()
        while (k := (r.now() - t0) / self.s.grasp_close_s) < 1.0:
            r.gripper("position", start + k * (end - start))
            await self._tick()
            r.hold()
        r.gripper("open")
        await self._wait(params.get("settle_s", self.s.release_settle_s))
        self.memory.holding = False
        return {"opening_mm": mm(r.opening())}

    async def retreat(self, params: dict[str, float]) -> dict[str, float]:
        """Straight up by retreat_height."""
        r = self.robot
        target = r.tcp()
        target[2] += params.get("height", self.s.retreat_height)
        duration = await self.line_to(target, r.hand_yaw(), self.s.line_speed)
        return {"move_s": round(duration, 3)}


__all__ = ["BASELINE_REASON", "LEARNED", "LEARNED_REASON", "MIN_JERK", "MIN_JERK_REFUSED",
           "NOT_RAISED", "NO_TRAJECTORY", "OUT_OF_RANGE", "OVER_THE_TOP", "PlaceActions", "RAISED",
           "REFUSED", "TP_REASON", "TP_UNAVAILABLE"]
