"""Ground truth about the obstacle, for scoring only (never for control): in how many samples
(one every :data:`SAMPLE_TICKS` 10 ms ticks) the robot or a block touched the scene's
``obstacle`` body, the deepest contact
and the largest contact force, and the nearest the gripper and the blocks came to it
(``mj_geomDistance``). Reads MuJoCo's arrays after each tick; a scene without an obstacle has
no watch (:meth:`ObstacleWatch.of` returns None)."""

from __future__ import annotations

import os

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede the mujoco import

import mujoco  # noqa: E402

from sim_bridge.scene import OBSTACLE  # noqa: E402

ROBOT = "robot"  # the toucher name of every robot geom
TICK_S = 0.01  # the simulator node's tick (sim_bridge.node: TICK_STEPS of 1 ms)
CLEARANCE_RANGE = 0.25  # m: farther than this counts as this far (mj_geomDistance's distmax)
# Sampled every other tick: a sample costs ~0.1 ms, a fifth of a tick's physics (0.43 ms) when
# run faster than real time; contacts that last under 20 ms may go uncounted.
SAMPLE_TICKS = 2
EXACT_WITHIN = 0.05  # m: clearances below this are exact; above it a lower bound (>= this)


class ObstacleWatch:
    """Contacts with, and clearance to, the obstacle of ``model``'s scene."""

    def __init__(self, model: mujoco.MjModel, obstacle_geoms: list[int],
                 touchers: dict[int, str], near: list[int]) -> None:
        self.model = model
        self._obstacle = set(obstacle_geoms)
        self._obstacle_list = obstacle_geoms
        self._is_obstacle = np.zeros(model.ngeom, dtype=bool)  # a lookup: cheaper than isin
        self._is_obstacle[obstacle_geoms] = True
        self._touchers = touchers  # geom id -> "robot" or a block's name
        self._near = np.asarray(near, dtype=np.intp)  # the geoms whose clearance is watched
        self._near_ids = list(near)  # the same, as ints for mj_geomDistance
        self._near_rbound = model.geom_rbound[self._near].copy()
        self.contact_samples: dict[str, int] = {}
        self.max_penetration = 0.0
        self.max_force = 0.0
        self.min_clearance = CLEARANCE_RANGE
        self._force = np.zeros(6)
        self._ticks = 0

    @classmethod
    def of(cls, model: mujoco.MjModel) -> ObstacleWatch | None:
        """The watch of ``model``'s ``obstacle`` body; None if the scene has none."""
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBSTACLE)
        if body < 0:
            return None
        geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == body]
        torso = model.body("torso").id
        touchers: dict[int, str] = {}
        near: list[int] = []
        for g in range(model.ngeom):
            b = int(model.geom_bodyid[g])
            if b == body or not (model.geom_contype[g] or model.geom_conaffinity[g]):
                continue  # the obstacle itself, and visual geoms
            if _descends(model, b, torso):
                touchers[g] = ROBOT
                if "gripper" in model.body(b).name or model.body(b).name.endswith("_hand"):
                    near.append(g)
            elif model.body_jntnum[b] and model.jnt_type[model.body_jntadr[b]] == mujoco.mjtJoint.mjJNT_FREE:
                touchers[g] = model.body(b).name
                if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX and model.geom(g).name:
                    near.append(g)  # a brick's slab and walls: its outline, studs aside
        return cls(model, geoms, touchers, near)

    def tick(self, data: mujoco.MjData) -> None:
        """After each 10 ms tick: every :data:`SAMPLE_TICKS`-th, a sample of its contacts and
        clearance."""
        self._ticks += 1
        if self._ticks % SAMPLE_TICKS:
            return
        self.update(data)
        self.update_clearance(data)

    def update(self, data: mujoco.MjData) -> None:
        """Count one sample's contacts (MuJoCo's contacts after its last step)."""
        n = data.ncon
        if n == 0:
            return
        pairs = data.contact.geom[:n]
        hits = np.flatnonzero(self._is_obstacle[pairs].any(axis=1))
        touched: set[str] = set()
        for i in hits.tolist():  # few, and only while something touches the obstacle
            g1, g2 = (int(v) for v in pairs[i])
            who = self._touchers.get(g2 if g1 in self._obstacle else g1)
            if who is None:
                continue
            touched.add(who)
            self.max_penetration = max(self.max_penetration, -float(data.contact.dist[i]))
            mujoco.mj_contactForce(self.model, data, i, self._force)
            self.max_force = max(self.max_force, abs(float(self._force[0])))
        for who in touched:
            self.contact_samples[who] = self.contact_samples.get(who, 0) + 1

    def update_clearance(self, data: mujoco.MjData) -> float:
        """The gripper's and the blocks' distance from the obstacle now (m, at most
        :data:`CLEARANCE_RANGE`; negative when penetrating; exact below
        :data:`EXACT_WITHIN`, a lower bound of at least that above it); the minimum is kept."""
        nearest = CLEARANCE_RANGE
        fromto = np.zeros(6)
        m, near, xpos = self.model, self._near, data.geom_xpos
        for o in self._obstacle_list:
            # A geom's bounding sphere against the obstacle's box gives a lower bound; the
            # exact distance is worked out only where that bound is within EXACT_WITHIN.
            local = (xpos[near] - xpos[o]) @ data.geom_xmat[o].reshape(3, 3)
            outside = np.maximum(np.abs(local) - m.geom_size[o], 0.0)  # to the obstacle's box
            gap = np.sqrt((outside * outside).sum(axis=1)) - self._near_rbound
            close = gap < EXACT_WITHIN
            if not close.all():
                nearest = min(nearest, max(EXACT_WITHIN, float(gap[~close].min())))
            for k in np.flatnonzero(close).tolist():
                d = mujoco.mj_geomDistance(m, data, o, self._near_ids[k], CLEARANCE_RANGE, fromto)
                nearest = min(nearest, float(d))
        self.min_clearance = min(self.min_clearance, nearest)
        return nearest

    def summary(self) -> dict[str, object]:
        """SimTruth's ``obstacle`` field (protocol.messages.ObstacleTruth) as a dict."""
        return {"contact_samples": dict(self.contact_samples),
                "sample_s": SAMPLE_TICKS * TICK_S, "max_penetration": self.max_penetration,
                "max_force": self.max_force, "min_clearance": self.min_clearance}


def _descends(model: mujoco.MjModel, body: int, ancestor: int) -> bool:
    """Whether ``body`` is ``ancestor`` or below it in the kinematic tree."""
    while body > 0:
        if body == ancestor:
            return True
        body = int(model.body_parentid[body])
    return ancestor == 0
