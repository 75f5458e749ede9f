"""Per-joint smoothing factors: checked, read from ``lfd tune-smoother --json``, as arrays.

A joint's alpha and gamma come from, lowest first: the global ``alpha``/``gamma``, the
tuner's JSON file (the joints it tuned, the optimum of one criterion), the explicit
per-joint table (``[smoother.joints.HandRight] alpha = 0.78``). Every joint name is a
Kinect v2 joint name; anything else is an error naming it and the valid names.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from protocol.kinect import JOINT_INDEX, KINECT_JOINTS

FACTORS = ("alpha", "gamma")
# The optima a tuner file holds per joint: "balanced" or "<criterion>.<global|box>".
CRITERIA = ("balanced", "forecast_mse.global", "forecast_mse.box", "smoothed_mse.global",
            "smoothed_mse.box")

JointFactors = dict[str, dict[str, float]]  # joint name -> {"alpha": a, "gamma": g} (either)


def check_factor(name: str, value: object) -> float:
    """A smoothing factor as a float in (0, 1]; the error names it."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{name} must be a number in (0, 1], got {value!r}")
    if not (math.isfinite(value) and 0.0 < value <= 1.0):
        raise ValueError(f"{name} must be in (0, 1], got {value!r}")
    return float(value)


def _check_joint(name: str, where: str) -> None:
    if name not in JOINT_INDEX:
        raise ValueError(f"{where}: unknown joint {name!r}; valid joints: "
                         f"{', '.join(KINECT_JOINTS)}")


def check_joint_factors(joints: Mapping[str, Mapping[str, object]],
                        where: str = "joints") -> JointFactors:
    """``{joint: {"alpha": a, "gamma": g}}`` (either factor may be left out) checked: Kinect
    joint names, only alpha and gamma, each in (0, 1]. Returns a plain copy."""
    out: JointFactors = {}
    for joint, factors in joints.items():
        _check_joint(joint, where)
        if not isinstance(factors, Mapping):
            raise ValueError(f"{where}.{joint} must be a table of alpha and/or gamma, "
                             f"got {factors!r}")
        unknown = sorted(set(factors) - set(FACTORS))
        if unknown:
            raise ValueError(f"{where}.{joint}: unknown field(s) {', '.join(unknown)}; "
                             f"known: {', '.join(FACTORS)}")
        out[joint] = {k: check_factor(f"{where}.{joint}.{k}", v) for k, v in factors.items()}
    return out


def parse_joint_factors(text: str) -> JointFactors:
    """The command-line form ``HandRight.alpha=0.78,HandRight.gamma=0.885`` as a table."""
    out: dict[str, dict[str, object]] = {}
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        name, eq, value = item.partition("=")
        joint, dot, factor = name.strip().partition(".")
        if not eq or not dot:
            raise ValueError(f"joints: {item!r} is not JOINT.alpha=V or JOINT.gamma=V")
        try:
            number: object = float(value)
        except ValueError:
            number = value.strip()  # check_factor names it
        out.setdefault(joint, {})[factor] = number
    return check_joint_factors(out)


def factors_from_tuning(doc: object, criterion: str = "balanced",
                        where: str = "tuning") -> JointFactors:
    """Per-joint alpha and gamma from an ``lfd tune-smoother --json`` document: the optimum
    of ``criterion`` (one of :data:`CRITERIA`) for every joint in it."""
    if criterion not in CRITERIA:
        raise ValueError(f"unknown criterion {criterion!r}; known: {', '.join(CRITERIA)}")
    if not isinstance(doc, dict):
        raise ValueError(f"{where}: want a JSON object of joints, got {type(doc).__name__}")
    path = criterion.split(".")
    out: dict[str, dict[str, object]] = {}
    for joint, entry in doc.items():
        if joint == "_meta":  # the tuner's own record of how it ran
            continue
        _check_joint(joint, where)
        optimum: Any = entry
        for part in path:
            optimum = optimum.get(part) if isinstance(optimum, dict) else None
        if not isinstance(optimum, dict) or any(k not in optimum for k in FACTORS):
            raise ValueError(f"{where}: joint {joint} has no {criterion} alpha and gamma")
        out[joint] = {k: optimum[k] for k in FACTORS}
    if not out:
        raise ValueError(f"{where}: no joints in it")
    return check_joint_factors(out, where)


def read_tuning(path: str | Path, criterion: str = "balanced") -> JointFactors:
    """:func:`factors_from_tuning` of a JSON file; errors name the file."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as err:
        raise ValueError(f"cannot read smoother params {path}: {err.strerror or err}") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"smoother params {path} is not valid JSON: {err}") from None
    return factors_from_tuning(doc, criterion, where=str(path))


def factor_arrays(alpha: float, gamma: float,
                  joints: Mapping[str, Mapping[str, float]]) -> tuple[np.ndarray, np.ndarray]:
    """Alpha and gamma per Kinect joint, shape (25,) each: the global value for every joint
    not in ``joints`` (or without that factor there)."""
    a = np.full(len(KINECT_JOINTS), float(alpha))
    g = np.full(len(KINECT_JOINTS), float(gamma))
    for joint, factors in joints.items():
        i = JOINT_INDEX[joint]
        a[i] = factors.get("alpha", a[i])
        g[i] = factors.get("gamma", g[i])
    return a, g
