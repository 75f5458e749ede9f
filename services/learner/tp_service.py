"""The learner's task-parameterised skills: fitted at learn time next to the joint-space GMM
(``skill_kind = "tp"``), kept in the store's ``tp_models/`` shelf, and reproduced for a new
layout when the executor asks on ``learner/reproduce/{skill}``.

The node's shell for :mod:`services.learner.tp_skill` (pure): this module owns the cache of
fitted models and the store access; the node calls :meth:`TPSkills.fit` from its fit worker
and :meth:`TPSkills.answer` from its Zenoh query thread.
"""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np
import zenoh

from protocol.keys import Keys
from protocol.messages import Header, SkillModel, SkillRange, SkillReproduction
from services.learner import tp_skill
from services.learner.gmm import GMMParams, ModelError
from services.learner.store import DemoStore, StoreError
from services.learner.tpgmm import TPGMM, fit_tpgmm

log = logging.getLogger("lfd.learner.tp")


def hand_paths(arm: str, joint_names: tuple[str, ...], demos: np.ndarray) -> np.ndarray | None:
    """Hand paths (M, T, 3) of stacked demonstrations ``demos`` (M, T, 1 + n: phase, then the
    joints ``joint_names``), or None when the joints lack S0-E1 (no hand path to learn)."""
    m, t, _ = demos.shape
    try:
        flat = tp_skill.hand_path(arm, joint_names, demos[:, :, 1:].reshape(m * t, -1))
    except ValueError:
        return None
    return flat.reshape(m, t, 3)


class TPSkills:
    """Fitted TP skills by name: fit and store, load on demand, answer reproduce queries."""

    def __init__(self, store: DemoStore, store_lock: threading.Lock, keys: Keys, arm: str,
                 n_points: int, duration_s: float) -> None:
        self.store, self.lock, self.keys = store, store_lock, keys
        self.arm, self.n_points, self.duration_s = arm, n_points, duration_s
        self._models: dict[str, tuple[TPGMM, dict[str, str]]] = {}  # skill -> model, lineage

    def fit(self, skill: str, demo_ids: list[str], demos: np.ndarray, hands: np.ndarray,
            n_states: int, seed: int, lineage: dict[str, str], header: Header) -> SkillModel:
        """Fit the skill's TP-GMM on the hand paths ``hands`` (M, T, 3) at the phases of
        ``demos`` (M, T, 1 + n) and store it (worker thread); ModelError or ValueError
        naming the demonstration that cannot be used."""
        t0 = time.perf_counter()
        tp_demos = [tp_skill.tp_demo(f"demo {i}", d[:, 0], h)
                    for i, d, h in zip(demo_ids, demos, hands, strict=True)]
        model = fit_tpgmm(tp_demos, n_states, seed=seed)
        model.params.lineage.update(lineage)
        model.params.lineage["fit_ms"] = f"{(time.perf_counter() - t0) * 1e3:.1f}"
        message = model.params.to_skill_model(skill)
        message.header = header
        with self.lock:
            self.store.save_tp_model(message)  # on disk before anyone is told
            self._models[skill] = (model, dict(message.lineage))
        return message

    def _model(self, skill: str) -> tuple[TPGMM, dict[str, str]]:
        """The skill's fitted model, from the cache or the store; LookupError saying why not."""
        with self.lock:
            if skill in self._models:
                return self._models[skill]
            if skill not in self.store.list_tp_models():
                raise LookupError(f"no TP model of skill {skill!r} (the learner fits one on "
                                  f"`learn` with skill_kind = \"tp\")")
            try:
                stored = self.store.load_tp_model(skill)
                model = TPGMM.from_params(GMMParams.from_skill_model(stored))
            except (StoreError, ModelError) as err:
                raise LookupError(f"TP model of skill {skill!r} unreadable: {err}") from None
            self._models[skill] = (model, dict(stored.lineage))
            return self._models[skill]

    def reproduce(self, skill: str, parameters: str) -> SkillReproduction:
        """The answer to one reproduce request: the hand path, or ok=False and why."""
        try:
            layout = tp_skill.parse_layout(parameters)
        except ValueError as err:
            return SkillReproduction(skill=skill, ok=False,
                                     reason=f"bad reproduce request {parameters!r}: {err}")
        try:
            model, lineage = self._model(skill)
            duration = self.duration_s or float(lineage.get("duration_s", "nan"))
            if not (math.isfinite(duration) and duration > 0):
                raise LookupError(f"TP model of skill {skill!r} has no duration in its lineage")
            skill_range: SkillRange | None = tp_skill.range_from_lineage(lineage)
            path = tp_skill.reproduce(model, layout, skill, lineage.get("arm", self.arm),
                                      duration, self.n_points, skill_range)
        except (LookupError, ModelError) as err:
            return SkillReproduction(skill=skill, ok=False, reason=str(err),
                                     layout=layout.as_dict())
        return SkillReproduction(skill=skill, ok=True, path=path, layout=layout.as_dict())

    def answer(self, key_expr: str, parameters: str) -> list[tuple[str, SkillReproduction]]:
        """Replies to a query on ``key_expr`` (Zenoh thread): one per stored TP skill the key
        matches, or for a concrete key naming no TP skill, a refusal saying so."""
        want = zenoh.KeyExpr(key_expr)
        with self.lock:
            known = set(self.store.list_tp_models()) | set(self._models)
        skills = [s for s in sorted(known) if want.intersects(zenoh.KeyExpr(self.keys.reproduce(s)))]
        if not skills and "*" not in key_expr:
            try:
                skills = [self.keys.parse(key_expr)[1]["skill"]]
            except (LookupError, KeyError):
                return []
        replies = []
        for skill in skills:
            reply = self.reproduce(skill, parameters)
            if not reply.ok:
                log.warning("reproduce %s refused: %s", skill, reply.reason)
            replies.append((self.keys.reproduce(skill), reply))
        return replies
