"""Inserting A on B (the task's reproduce/insert states): the guarded press and, when A
stopped high on B's stud tops, the search. The policy (speeds, slow zone, force taper, the
guard, where to press next) is the pure core :mod:`services.executor.press`; this module
measures, calls it and commands."""

from __future__ import annotations

import math

import numpy as np

from services.executor import ik, press
from services.executor.actions import ActionFailed, ActionsBase, mm

# The press moves a fraction of a millimetre per command: IK errors of the default tolerance
# (0.2 mm) would be as large as the step and shake the wrist sensor by a few newtons.
PRESS_IK = ik.IKConfig(tol_position=1e-6, tol_orientation=1e-5, restarts=0)


class InsertActions(ActionsBase):
    """insert: press, search, press again."""

    async def _press(self, xy: np.ndarray, yaw: float, seated_tcp_z: float | None
                     ) -> tuple[press.InsertDecision, dict[str, float], np.ndarray, float]:
        """One guarded press at TCP ``xy``: the decision, numbers, where the contact is (xy
        from the hand axis on A's underside, m, from the wrist wrench) and how it twists A
        about the press axis (N m).

        Each update measures the press force (its peak since the last update) and the TCP
        height, asks :class:`press.GuardedInsert` for the next target (its speed policy
        streams the target down fast in free air, slowly near the seat and once touching) and
        commands it; at the end it eases off to the measured height."""
        r = self.robot
        s = self.s
        await self._tick()
        r.press_force_since()  # the window starts with this press
        # The wrench in free air (A held above B): what the contact adds is the difference.
        ep0 = r.endpoint()
        free = (np.zeros(3), np.zeros(3)) if ep0 is None else \
            (np.asarray(ep0.force, dtype=float), np.asarray(ep0.torque, dtype=float))
        gi = press.GuardedInsert.start(float(r.tcp()[2]), r.now(), s.insert,
                                       seated_z=seated_tcp_z, stud_height=s.stud_height)
        q_seed = q_last = r.q()
        lever = np.zeros(2)
        twist = 0.0  # N m about the press axis at the end (what the contact twists A by)
        while True:
            force = r.press_force_since()  # peaks between updates count
            z = float(r.tcp()[2])
            lead = gi.target_z - z
            gi, dec = gi.update(z, force, r.now())
            target = np.array([xy[0], xy[1], dec.target_z])
            res = ik.solve_down(s.arm, target + [0.0, 0.0, s.tcp_offset], yaw, q_seed,
                                q_rest=q_seed, config=PRESS_IK)
            if not res.ok:
                raise ActionFailed(f"unreachable: press target: {res.reason}")
            q_seed = res.q
            if dec.terminal:
                ep = r.endpoint()
                if ep is not None:
                    # The contact is on A's underside, below the hand-frame origin the
                    # wrench is measured about.
                    plane = -(s.tcp_offset + s.grasp_offset_z + s.block_height / 2)
                    at = press.contact_point(np.asarray(ep.force) - free[0],
                                             np.asarray(ep.torque) - free[1], plane)
                    lever = np.zeros(2) if at is None else at
                    twist = float(ep.torque[2] - free[1][2])
                break
            r.send(res.q)
            q_last = res.q
            # Goals insert.command_period_s apart (robot time): the robot estimates a streamed
            # goal's speed from the spacing of arrivals, and goals that pile up while it is
            # busy (a camera render) arrive together and make the target jump. Fewer, wider
            # spaced goals pile up less.
            t_next = r.now() + s.insert.command_period_s - 0.25 * r.period
            await self._tick()
            while r.now() < t_next:
                await self._tick()
        # Ease off to the measured height, linearly over relax_s from the last target (under
        # load 1.6-1.9 mm below the hand). Faster ease-offs dropped the force sooner but let
        # A, squeezed onto the studs, spring back against the palm: single 17-23 N samples
        # while unloading (a 0.12 s smoothstep in 6 of 9 trials of eval seeds 9504-9506, 0.3
        # s in 2 of 10; this ramp in none of 4). Then watch a moment so that a peak still on
        # its way is counted.
        t0 = r.now()
        while (k := (r.now() - t0) / s.insert.relax_s) < 1.0:
            r.send(q_last + k * (q_seed - q_last))
            await self._tick()
        r.send(q_seed)
        await self._wait(0.1)
        z_end = float(r.tcp()[2])
        detail = {"travel_mm": mm(gi.z_start - z_end), "force_n": round(force, 3),
                  "lead_mm": mm(-lead), "twist_nm": round(twist, 4)}
        if seated_tcp_z is not None:
            detail["seat_height_error_mm"] = mm(z_end - seated_tcp_z)
        return dec, detail, lever, twist

    async def insert(self, params: dict[str, float]) -> dict[str, float]:
        """Guarded press: small steps down until the press force reaches the threshold; abort
        above the limit, on a timeout or after too much travel; then check the height. A
        press that stops high (A on B's stud tops) backs off, shifts A towards the touching
        rim (or, when the contact says nothing new about where it is, turns A the way the
        contact twists it) and presses again, up to insert.search_attempts times, never
        twice at the same place (:func:`press.next_press`)."""
        r = self.robot
        s = self.s
        policy = s.insert
        xy = (self.memory.insert_xy if self.memory.insert_xy is not None
              else r.tcp()[:2]).copy()
        yaw = r.hand_yaw()
        b = self.memory.b
        seated_tcp_z = (None if b is None else
                        self._block_z(b) + s.block_height + s.grasp_offset_z)
        xy0, yaw0 = xy.copy(), yaw
        tried = [(xy.copy(), yaw)]
        for attempt in range(policy.search_attempts + 1):
            dec, detail, lever, twist = await self._press(xy, yaw, seated_tcp_z)
            detail.update(peak_force_n=round(r.peak_press, 3), attempts=float(attempt + 1),
                          search_x_mm=mm(xy[0] - xy0[0]), search_y_mm=mm(xy[1] - xy0[1]),
                          search_yaw_deg=round(math.degrees(math.remainder(yaw - yaw0, math.tau)), 2))
            if dec.outcome != "seated":
                raise ActionFailed(press.FAILURE_CAUSES[dec.outcome], detail)
            high = seated_tcp_z is not None and \
                policy.stopped_high(detail["seat_height_error_mm"] * 1e-3)
            if not high:
                self.memory.insert_xy = xy
                return detail
            detail["contact_x_mm"], detail["contact_y_mm"] = mm(lever[0]), mm(lever[1])
            b_yaw = 0.0 if b is None else b.yaw
            nxt = None if attempt == policy.search_attempts else \
                press.next_press(xy, yaw, yaw0, lever, twist, tried, b_yaw, policy)
            if nxt is None:
                break
            self.log(f"insert: stopped {detail['seat_height_error_mm']:.1f} mm high, contact "
                     f"at {np.round(lever * 1e3, 1).tolist()} mm, twist {twist:.4f} N m: "
                     f"shifting {np.round((nxt[0] - xy) * 1e3, 2).tolist()} mm, turning "
                     f"{math.degrees(nxt[1] - yaw):.1f} deg")
            # Back off, move, and press again from just above the stud tops.
            up = r.tcp()
            up[2] += policy.search_lift
            if seated_tcp_z is not None:  # clear the stud tops even if A went part way in
                up[2] = max(up[2], seated_tcp_z + s.stud_height + policy.search_lift)
            await self.line_to(up, yaw, s.fine_speed)
            xy, yaw = nxt
            tried.append((xy.copy(), yaw))
            await self.line_to(np.array([xy[0], xy[1], up[2]]), yaw, s.fine_speed)
        raise ActionFailed("not seated: stopped high (misaligned?)", detail)


__all__ = ["InsertActions", "PRESS_IK"]
