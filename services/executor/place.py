"""Placing A on B (the task's reproduce/place states and what follows the press): carry A
above B (the learned trajectory, or a min-jerk joint move, the result saying which and
why), align it from the perceived A-B offset, release it and retreat."""

from __future__ import annotations

import asyncio
import math

import numpy as np

from protocol import kinematics
from protocol.messages import ObjectDetection, Trajectory
from services.executor import ik, motions
from services.executor.actions import PREMOVE_TOL, A, ActionFailed, ActionsBase, B, mm

# The transport paths (ActionResult.path) and the reasons given for them (path_reason).
LEARNED, MIN_JERK = "learned", "min_jerk"
LEARNED_REASON = "learned trajectory received"  # plus the planner's note when it slowed it
NO_TRAJECTORY = "no learned trajectory received"
REFUSED = "learned trajectory refused"  # plus the planner's reason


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
        received, one without this arm's joints, or one the planner refused). The result's
        ``path`` says which ran ("learned" or "min_jerk") and ``path_reason`` why."""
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
        plan, why = await self._learned_plan(traj, q_now, q_goal, yaw)
        if plan is not None and traj is not None:
            self.path_taken = (LEARNED, why)
            detail["used_learned_trajectory"] = 1.0
            learned_s = float(traj.times.numpy()[-1] - traj.times.numpy()[0])
            detail["learned_s"] = round(learned_s, 3)
            # Plans are sampled by time; the learned one starts at the grasp configuration.
            if np.abs(plan.q[0] - r.q()).max() > PREMOVE_TOL:
                await self.move_joints(plan.q[0])
            await self._run_plan(plan.times, plan.q)
            detail["move_s"] = round(float(plan.times[-1]), 3)
            # Lowest point of A on the way, over B's stud tops (a path that sags is reported).
            z_min = float((kinematics.fk_hand(self.s.arm, plan.q)[:, 2, 3]).min()) - self.s.tcp_offset
            detail["min_tcp_z"] = round(z_min, 4)
        else:
            self.path_taken = (MIN_JERK, why)
            self.log(f"transport: {why}; a min-jerk joint move instead")
            if why.startswith(REFUSED):
                detail["learned_refused"] = 1.0
            detail["move_s"] = round(await self.move_joints(q_goal), 3)
        self._check_holding("during transport")
        detail["tcp_error_mm"] = mm(float(np.linalg.norm(r.tcp() - goal_tcp)))
        return detail

    async def _learned_plan(self, traj: Trajectory | None, q_now: np.ndarray,
                            q_goal: np.ndarray, yaw: float) -> tuple[motions.Plan | None, str]:
        """The carry planned from the learned trajectory and why it is used, or None and
        why not."""
        if traj is None:
            return None, NO_TRAJECTORY
        learned, missing = self._arm4(traj)
        if learned is None:
            return None, missing
        times = traj.times.numpy().astype(float)
        plan = await asyncio.to_thread(
            motions.transport_plan, self.s.arm, learned, times, q_now, q_goal, yaw,
            speed_fraction=self._joint_speed_fraction())
        if not plan.ok:
            return None, f"{REFUSED}: {plan.reason}"
        return plan, LEARNED_REASON + (f"; {plan.reason}" if plan.reason else "")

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


__all__ = ["LEARNED", "LEARNED_REASON", "MIN_JERK", "NO_TRAJECTORY", "PlaceActions", "REFUSED"]
