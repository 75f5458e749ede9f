"""Picking block A (the task's reproduce/pick states): locate both blocks, approach A from
above, descend, grasp and lift, each checked (the fingers must hold something) and each
failure named."""

from __future__ import annotations

import math

import numpy as np

from protocol import kinematics
from protocol.messages import ObjectDetection
from services.executor import ik, motions
from services.executor.actions import A, ActionFailed, ActionsBase, B, mm

# A detection this far (m) from the remembered one means the block was moved (per-frame
# noise is about 0.5 mm).
MOVED = 0.005


class PickActions(ActionsBase):
    """locate, approach, descend, grasp, lift."""

    async def locate(self, params: dict[str, float]) -> dict[str, float]:
        """Both blocks in the latest detections; remembers them for the steps that follow."""
        objs = await self._await_objects((A, B), params.get("wait_s", self.s.locate_wait_s))
        for label in (A, B):
            if not self._on_table(objs[label]):
                raise ActionFailed(f"object not found: {label} not on the table",
                                   {"z": round(objs[label].position[2], 4)})
        m = self.memory
        m.obstacles = []
        self._obstacles()  # this layout's obstacles, remembered from these fresh detections
        (m.a, m.b), frames = await self._averaged((A, B), objs)
        m.holding = False
        m.insert_xy = m.place_xy = None
        m.a_in_hand = np.zeros(3)
        return {"a_x": m.a.position[0], "a_y": m.a.position[1], "a_z": m.a.position[2],
                "a_yaw": m.a.yaw, "b_x": m.b.position[0], "b_y": m.b.position[1],
                "b_z": m.b.position[2], "b_yaw": m.b.yaw,
                "a_frames": float(frames[A]), "b_frames": float(frames[B])}

    async def _await_objects(self, labels: tuple[str, ...], wait: float,
                             since: float | None = None) -> dict[str, ObjectDetection]:
        t_end = self.robot.now() + wait
        while True:
            objs = self._fresh(since)
            if all(lbl in objs for lbl in labels):
                return objs
            if self.robot.now() > t_end:
                missing = [lbl for lbl in labels if lbl not in objs]
                raise ActionFailed(f"object not found: {', '.join(missing)}",
                                   {"waited_s": round(wait, 3)})
            await self._tick()
            self.robot.hold()

    async def _averaged(self, labels: tuple[str, ...], first: dict[str, ObjectDetection]
                        ) -> tuple[list[ObjectDetection], dict[str, int]]:
        """Each label's detections over locate_average_s (robot time, new frames only,
        plausible ones only, starting with ``first``) merged into one by
        :func:`motions.mean_detection`, and how many frames each merged; the arm holds
        meanwhile."""
        r = self.robot
        seen = {lbl: [first[lbl]] for lbl in labels}
        stamp = d[0] if (d := r.detections()) is not None else -math.inf
        t_end = r.now() + self.s.locate_average_s
        while r.now() < t_end:
            await self._tick()
            r.hold()
            d = r.detections()
            if d is None or d[0] <= stamp:
                continue
            stamp = d[0]
            for lbl in labels:
                det = self._fresh().get(lbl)
                if self._on_table(det):
                    assert det is not None
                    seen[lbl].append(det)
        out = []
        for lbl in labels:
            dets = seen[lbl]
            pos, yaw = motions.mean_detection(np.array([x.position for x in dets]),
                                              np.array([x.yaw for x in dets]))
            out.append(ObjectDetection(label=lbl, position=pos.tolist(), yaw=yaw,
                                       pixel=dets[-1].pixel, area_px=dets[-1].area_px,
                                       confidence=float(np.mean([x.confidence for x in dets]))))
        return out, {lbl: len(seen[lbl]) for lbl in labels}

    def _grasp_tcp(self, a: ObjectDetection) -> np.ndarray:
        return np.array([a.position[0], a.position[1], self._block_z(a) + self.s.grasp_offset_z])

    async def approach(self, params: dict[str, float]) -> dict[str, float]:
        """Open the gripper and go to APPROACH_HEIGHT above A, pointing down at A's yaw."""
        r = self.robot
        a = self._refresh(A)
        known = self.memory.a
        if known is None or np.linalg.norm(np.subtract(a.position, known.position)) > MOVED:
            # A moved since locate (or was never located): average its new place afresh.
            a = (await self._averaged((A,), {A: a}))[0][0]
        else:
            a = known  # still where locate's average put it
        self.memory.a = a
        yaw = ik.symmetric_yaw(a.yaw, self.rest_yaw)
        above = self._grasp_tcp(a)
        above[2] = self.s.table_z + self.s.approach_height
        q_goal = self._solve(above, yaw)
        # Coming back from low down at the block (a grasp retry): straight up first, so the
        # fingers do not sweep the block sideways.
        hand = kinematics.fk_hand(self.s.arm, r.q())
        tcp = r.tcp()
        if (tcp[2] < above[2] - 0.05 and np.linalg.norm(tcp[:2] - above[:2]) < 0.1
                and kinematics.down_angle(hand[:3, :3]) < math.radians(10)):
            r.gripper("open")
            up = r.tcp()
            up[2] = above[2]
            await self.line_to(up, r.hand_yaw(), self.s.line_speed, what="rise off the block")
        r.gripper("open")
        self.memory.holding = False
        duration = await self.move_joints(q_goal, what="approach")
        err = float(np.linalg.norm(r.tcp() - above))
        return {"move_s": round(duration, 3), "tcp_error_mm": mm(err), "yaw": yaw}

    async def descend(self, params: dict[str, float]) -> dict[str, float]:
        """Straight down to the grasp height over A (gripper open)."""
        r = self.robot
        a = self.memory.a or self._refresh(A)
        target = self._grasp_tcp(a)
        yaw = ik.symmetric_yaw(a.yaw, r.hand_yaw())
        duration = await self.line_to(target, yaw, self.s.descend_speed, what="descent")
        err = float(np.linalg.norm(r.tcp() - target))
        return {"move_s": round(duration, 3), "tcp_error_mm": mm(err)}

    async def grasp(self, params: dict[str, float]) -> dict[str, float]:
        """Close, wait, and check the fingers: not fully closed (and not blocked) = holding."""
        r = self.robot
        # Close as a ramp of the opening, not in one go: fingers slammed shut bite into the
        # brick and pop it up against the palm (or spike the wrist force) in the simulator.
        start = r.opening() if math.isfinite(r.opening()) else self.s.grasp_max_opening
        t0 = r.now()
        while (k := (r.now() - t0) / self.s.grasp_close_s) < 1.0:
            r.gripper("position", max(start * (1.0 - k), 0.0))
            await self._tick()
            r.hold()
        r.gripper("close")
        await self._wait(params.get("settle_s", self.s.grasp_settle_s))
        opening = r.opening()
        detail = {"opening_mm": mm(opening)}
        if not math.isfinite(opening):
            raise ActionFailed("grasp failed: no finger reading", detail)
        if opening < self.s.grasp_min_opening:
            raise ActionFailed("grasp failed: fingers closed on nothing", detail)
        if opening > self.s.grasp_max_opening:
            raise ActionFailed("grasp failed: fingers did not close", detail)
        m = self.memory
        m.holding = True
        m.grasp_yaw = r.hand_yaw()
        m.a_in_hand = np.zeros(3)
        if m.a is not None:
            m.yaw_in_hand = ik.wrap_angle(2 * (m.a.yaw - m.grasp_yaw)) / 2  # mod pi
            # Where A sits in the hand: from A as located, except across the fingers
            # (hand y), where closing centres it.
            rot = kinematics.fk_hand(self.s.arm, r.q())[:3, :3]
            off = rot.T @ (np.asarray(m.a.position) - r.tcp())
            m.a_in_hand = np.array([off[0], 0.0, off[2]])
            detail["a_in_hand_x_mm"] = mm(off[0])
        return detail

    async def lift(self, params: dict[str, float]) -> dict[str, float]:
        """Straight up by lift_height, then check the block is still between the fingers."""
        r = self.robot
        target = r.tcp()
        target[2] += params.get("height", self.s.lift_height)
        duration = await self.line_to(target, r.hand_yaw(), self.s.line_speed, what="lift")
        opening = self._check_holding("during lift")
        return {"move_s": round(duration, 3), "opening_mm": mm(opening)}


__all__ = ["MOVED", "PickActions"]
