"""Gaussian mixture encoding of demonstrations (thesis §5.2.2, §5.3.3, eq. 5.1-5.2).

EM is scikit-learn's ``GaussianMixture`` with the thesis' settings (Tables 5.1, 5.2):
full covariances, k-means initialisation, 5 states, at most 100 EM steps, tolerance
1e-4. Differences worth knowing:

* sklearn's ``tol`` is on the change of the *per-sample mean* log-likelihood lower bound,
  the thesis' ``maxDiffLL`` (Calinon's EM) on the relative change of the total; both
  stop EM once it has flattened out, the numbers are not the same.
* sklearn has no minimum step count; the thesis' ``nbMinSteps`` = 5 is added by
  continuing a fit that stopped earlier one warm-started step at a time.
* ``reg_covar`` = 1e-6 is added to every covariance diagonal. Joint angles are radians
  and time is normalised to [0, 1], so that is a floor of 1e-3 in standard deviation:
  far below the spread of real demonstrations but enough to keep a component that
  sits on a nearly straight piece of trajectory positive definite.

The model file (``MODEL.json``) is plain JSON a person can read: ``variables``,
``n_states``, ``priors``, ``means``, ``covariances``, ``fit`` (``log_likelihood``,
``iterations``, ``converged``, ``bic``), ``lineage``, plus ``format``, ``version``,
``skill`` and ``demo_ids``.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from protocol.arrays import NDArray
from protocol.messages import FitReport, SkillModel
from services.runtime.files import atomic_write

DEFAULT_STATES = 5
MAX_ITER = 100
MIN_ITER = 5
TOL = 1e-4
REG_COVAR = 1e-6
MODEL_FORMAT = "lfd-gmm"
MODEL_VERSION = 1


class ModelError(ValueError):
    """A model (file or message) that must not be used; the message names it and says why."""

    def __init__(self, where: str, reason: str) -> None:
        self.where, self.reason = where, reason
        super().__init__(f"{where}: {reason}")


@dataclass
class FitInfo:
    """How EM went. ``log_likelihood`` is the total over all data rows (natural log)."""

    log_likelihood: float = math.nan
    n_iter: int = 0
    converged: bool = False
    bic: float = math.nan


@dataclass
class GMMParams:
    """A fitted GMM over ``variables`` (``("t", q_1, ..)``): priors (K,), means (K, D),
    covariances (K, D, D)."""

    variables: tuple[str, ...]
    priors: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    fit: FitInfo = field(default_factory=FitInfo)
    lineage: dict[str, str] = field(default_factory=dict)
    demo_ids: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        self.variables = tuple(self.variables)
        self.priors = np.asarray(self.priors, dtype=float)
        self.means = np.asarray(self.means, dtype=float)
        self.covariances = np.asarray(self.covariances, dtype=float)
        self.lineage = {str(k): str(v) for k, v in self.lineage.items()}
        self.demo_ids = tuple(self.demo_ids)

    @property
    def n_states(self) -> int:
        return int(self.priors.shape[0])

    @property
    def dim(self) -> int:
        return len(self.variables)

    def check(self, where: str = "model") -> None:
        """Raise ModelError unless shapes agree, numbers are finite, priors are a
        distribution and every covariance is symmetric positive definite."""
        check_arrays(self.variables, self.priors, self.means, self.covariances, where)

    # ------------------------------------------------------------------ protocol message

    def to_skill_model(self, skill: str) -> SkillModel:
        return SkillModel(
            skill=skill,
            variables=list(self.variables),
            priors=NDArray.of(self.priors, "<f8"),
            means=NDArray.of(self.means, "<f8"),
            covariances=NDArray.of(self.covariances, "<f8"),
            n_states=self.n_states,
            fit=FitReport(
                log_likelihood=float(self.fit.log_likelihood), n_iter=int(self.fit.n_iter),
                converged=bool(self.fit.converged), bic=float(self.fit.bic),
            ),
            demo_ids=list(self.demo_ids),
            lineage=dict(self.lineage),
        )

    @classmethod
    def from_skill_model(cls, model: SkillModel) -> GMMParams:
        """From the wire message; refuses non-positive-definite covariances."""
        params = cls(
            variables=tuple(model.variables),
            priors=np.array(model.priors.numpy(), dtype=float),
            means=np.array(model.means.numpy(), dtype=float),
            covariances=np.array(model.covariances.numpy(), dtype=float),
            fit=FitInfo(model.fit.log_likelihood, model.fit.n_iter, model.fit.converged,
                        model.fit.bic),
            lineage=dict(model.lineage),
            demo_ids=tuple(model.demo_ids),
        )
        params.check(f"skill model {model.skill!r}")
        return params

    # ------------------------------------------------------------------ JSON model file

    def to_json_obj(self, skill: str = "") -> dict[str, Any]:
        return {
            "format": MODEL_FORMAT,
            "version": MODEL_VERSION,
            "skill": skill,
            "variables": list(self.variables),
            "n_states": self.n_states,
            "priors": self.priors.tolist(),
            "means": self.means.tolist(),
            "covariances": self.covariances.tolist(),
            "fit": {
                "log_likelihood": _json_float(self.fit.log_likelihood),
                "iterations": int(self.fit.n_iter),
                "converged": bool(self.fit.converged),
                "bic": _json_float(self.fit.bic),
            },
            "demo_ids": list(self.demo_ids),
            "lineage": dict(self.lineage),
        }

    def save(self, path: str | os.PathLike[str], skill: str = "") -> None:
        """Write MODEL.json atomically (temp file in the same directory, then rename)."""
        # msgspec writes floats in shortest round-trip form, so the file reloads exactly.
        body = msgspec.json.format(msgspec.json.encode(self.to_json_obj(skill)), indent=1)
        atomic_write(Path(path), body + b"\n")

    @classmethod
    def from_json_obj(cls, obj: Any, where: str = "model") -> GMMParams:
        if not isinstance(obj, Mapping):
            raise ModelError(where, "not a JSON object")
        if obj.get("format", MODEL_FORMAT) != MODEL_FORMAT:
            raise ModelError(where, f"format is {obj.get('format')!r}, expected {MODEL_FORMAT!r}")
        if int(_get(obj, "version", where, default=MODEL_VERSION)) > MODEL_VERSION:
            raise ModelError(where, f"version {obj['version']} is newer than {MODEL_VERSION}")
        variables = _get(obj, "variables", where)
        if not isinstance(variables, list) or not all(isinstance(v, str) for v in variables):
            raise ModelError(where, "variables must be a list of names")
        try:
            priors = np.asarray(_get(obj, "priors", where), dtype=float)
            means = np.asarray(_get(obj, "means", where), dtype=float)
            covs = np.asarray(_get(obj, "covariances", where), dtype=float)
        except (TypeError, ValueError) as err:
            raise ModelError(where, f"priors, means and covariances must be numbers ({err})") from None
        n_states = _get(obj, "n_states", where)
        if (not isinstance(n_states, int) or isinstance(n_states, bool) or priors.ndim != 1
                or n_states != priors.shape[0]):
            raise ModelError(where, f"n_states {n_states!r} does not match {priors.shape} priors")
        fit_obj = obj.get("fit") or {}
        if not isinstance(fit_obj, Mapping):
            raise ModelError(where, "fit must be an object")
        lineage = obj.get("lineage") or {}
        if not isinstance(lineage, Mapping):
            raise ModelError(where, "lineage must be an object")
        fit = FitInfo(
            log_likelihood=_float_or_nan(fit_obj.get("log_likelihood")),
            n_iter=int(fit_obj.get("iterations", fit_obj.get("n_iter", 0)) or 0),
            converged=bool(fit_obj.get("converged", False)),
            bic=_float_or_nan(fit_obj.get("bic")),
        )
        check_arrays(variables, priors, means, covs, where)
        return cls(
            variables=tuple(variables), priors=priors, means=means,
            covariances=_symmetrise(covs), fit=fit, lineage=dict(lineage),
            demo_ids=tuple(str(d) for d in obj.get("demo_ids") or ()),
        )

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> GMMParams:
        """Read MODEL.json; ModelError (naming the file) if it does not parse or is unsafe."""
        where = str(path)
        try:
            data = Path(path).read_bytes()
        except OSError as err:
            raise ModelError(where, f"cannot read ({err.strerror or err})") from None
        try:
            obj = msgspec.json.decode(data)
        except msgspec.DecodeError as err:
            raise ModelError(where, f"not valid JSON ({err})") from None
        return cls.from_json_obj(obj, where)


def _get(obj: Mapping[str, Any], key: str, where: str, default: Any = ...) -> Any:
    if key in obj:
        return obj[key]
    if default is ...:
        raise ModelError(where, f"missing {key!r}")
    return default


def _float_or_nan(v: Any) -> float:
    try:
        return float(v) if v is not None else math.nan
    except (TypeError, ValueError):
        return math.nan


def _json_float(v: float) -> float | None:
    # JSON has no NaN; an unknown figure is written as null.
    return float(v) if math.isfinite(v) else None


def _symmetrise(c: np.ndarray) -> np.ndarray:
    return 0.5 * (c + np.swapaxes(c, -1, -2))


def check_arrays(
    variables: Sequence[str], priors: np.ndarray, means: np.ndarray, covs: np.ndarray, where: str
) -> None:
    """The checks every loaded model passes; raises ModelError naming ``where``."""
    d = len(variables)
    if d < 2:
        raise ModelError(where, f"need at least 2 variables (time and one joint), got {d}")
    if len(set(variables)) != d:
        raise ModelError(where, f"repeated variable names in {list(variables)}")
    if priors.ndim != 1 or priors.shape[0] < 1:
        raise ModelError(where, f"priors must be a non-empty vector, got shape {priors.shape}")
    k = priors.shape[0]
    if means.shape != (k, d):
        raise ModelError(where, f"means must have shape {k}x{d}, got {means.shape}")
    if covs.shape != (k, d, d):
        raise ModelError(where, f"covariances must have shape {k}x{d}x{d}, got {covs.shape}")
    for name, arr in (("priors", priors), ("means", means), ("covariances", covs)):
        if not np.all(np.isfinite(arr)):
            raise ModelError(where, f"{name} contain NaN or inf")
    if (priors < 0).any() or abs(priors.sum() - 1.0) > 1e-6:
        raise ModelError(where, f"priors must be non-negative and sum to 1 (sum {priors.sum():.9g})")
    scale = np.abs(covs).max(axis=(1, 2))
    asym = np.abs(covs - np.swapaxes(covs, 1, 2)).max(axis=(1, 2))
    bad = np.nonzero(asym > 1e-9 * np.maximum(scale, 1e-300))[0]
    if bad.size:
        raise ModelError(where, f"covariance of state {int(bad[0])} is not symmetric")
    for i in range(k):
        try:
            np.linalg.cholesky(_symmetrise(covs[i]))
        except np.linalg.LinAlgError:
            raise ModelError(where, f"covariance of state {i} is not positive definite") from None


def fit_gmm(
    data: np.ndarray,
    variables: Sequence[str],
    n_states: int = DEFAULT_STATES,
    *,
    seed: int = 0,
    max_iter: int = MAX_ITER,
    min_iter: int = MIN_ITER,
    tol: float = TOL,
    reg_covar: float = REG_COVAR,
    lineage: Mapping[str, str] | None = None,
    demo_ids: Sequence[str] = (),
) -> GMMParams:
    """Fit a full-covariance GMM with k-means initialisation and EM (at least ``min_iter``,
    at most ``max_iter`` steps) to rows ``data``.

    Same data and seed give the same model. Several demonstrations are simply stacked
    rows (see :func:`services.learner.resample.stack`).
    """
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.mixture import GaussianMixture
    from threadpoolctl import threadpool_limits

    x = np.asarray(data, dtype=float)
    if x.ndim != 2 or x.shape[1] != len(variables):
        raise ValueError(f"data of shape {x.shape} does not match {len(variables)} variables")
    if not np.all(np.isfinite(x)):
        raise ValueError("data contain NaN or inf")
    if not 1 <= n_states <= x.shape[0]:
        raise ValueError(f"n_states must be in 1..{x.shape[0]} (the number of rows), got {n_states}")
    gm = GaussianMixture(
        n_components=n_states, covariance_type="full", tol=tol, reg_covar=reg_covar,
        max_iter=max_iter, n_init=1, init_params="kmeans", random_state=seed,
    )
    # A few hundred rows: BLAS/OpenMP threads only add start-up cost and fight the other
    # nodes for cores (10x slower measured on 2 shared cores), so EM runs on one thread.
    with warnings.catch_warnings(), threadpool_limits(limits=1):
        # Non-convergence is recorded in the fit report, not shouted on stderr.
        warnings.simplefilter("ignore", ConvergenceWarning)
        gm.fit(x)
        steps = int(gm.n_iter_)
        # The thesis' nbMinSteps: sklearn may stop after one or two steps (many states on
        # few rows); carry on one step at a time from where it stopped.
        if steps < min_iter:
            gm.set_params(warm_start=True, max_iter=1)
            while steps < min(min_iter, max_iter):
                gm.fit(x)
                steps += int(gm.n_iter_)
    fit = FitInfo(
        log_likelihood=float(gm.score(x) * x.shape[0]),
        n_iter=steps,
        converged=bool(gm.converged_),
        bic=float(gm.bic(x)),
    )
    lin = {"seed": str(seed), "reg_covar": repr(reg_covar), "tol": repr(tol),
           "max_iter": str(max_iter), "min_iter": str(min_iter), "n_rows": str(x.shape[0])}
    lin.update(lineage or {})
    return GMMParams(
        variables=tuple(variables), priors=gm.weights_.copy(), means=gm.means_.copy(),
        covariances=_symmetrise(gm.covariances_), fit=fit, lineage=lin, demo_ids=tuple(demo_ids),
    )
