"""Task-parameterised GMM and GMR (TP-GMM; Calinon 2016, "A tutorial on task-parameterized
movement learning and retrieval", §2-3; pbdlib's ``TP-GMM`` and product-of-Gaussians GMR).

A demonstration is a hand path ``p(t)`` in the robot's base frame (3-D, from forward
kinematics of the demonstrated joints) together with P task frames ``(A_j, b_j)`` in the
same base frame: here the grasp frame (block A's pose) and the place frame (block B's pose).

* **Fit.** Each demonstration is seen from every frame, ``X_j = A_j^-1 (p - b_j)``, time
  passing through unchanged, and one GMM (:func:`services.learner.gmm.fit_gmm`: k-means
  start, EM, the same regularisation and seeding) is fitted to the rows
  ``[t, X_1, .., X_P]``. Slicing its means and covariances gives, for every state k, one
  Gaussian ``[t, X_j]`` per frame; the time dimension is the same in all of them.
* **Reproduce** for new frames ``(A'_j, b'_j)`` (pbdlib's TP-GMR): GMR of every frame's
  view on time (:class:`services.learner.gmr.GMR`, built once per model), each frame's
  Gaussian path moved into its new frame (``mu = A' mu + b'``, ``Sigma = A' Sigma A'^T``),
  and the P Gaussians multiplied at every time step (``Sigma = (sum_j Sigma_j^-1)^-1``,
  ``mu = Sigma sum_j Sigma_j^-1 mu_j``). A frame whose view is tight at that time (the
  grasp frame near the start, the place frame near the end) dominates the product.
* The tutorial's other order, the Gaussians of every state moved with the time-augmented
  transform ``blockdiag(1, A'_j)``, ``[0, b'_j]`` and multiplied, then one GMR, is
  :meth:`TPGMM.product` and ``reproduce(.., method="states")``. Within one state the two
  orders agree; the state product's time marginal, though, is the P frames' shared time
  marginal multiplied by how well the frames agree, so for a layout unlike the
  demonstrations a state can take over at the wrong time. Measured in
  tests/unit/test_tpgmm.py; "frames" is the default.

Time should be normalised to [0, 1] (a phase) and positions be in metres, so that
``REG_COVAR`` (1e-6 on every variance) is a floor of 1 mm in position and 1e-3 in phase.
Everything is vectorised over states and query times; only the P frames are a Python loop.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from services.learner.gmm import (
    DEFAULT_STATES,
    MAX_ITER,
    MIN_ITER,
    REG_COVAR,
    TOL,
    GMMParams,
    ModelError,
    fit_gmm,
)
from services.learner.gmr import GMR

SPACE_DIM = 3  # hand position x, y, z in metres
AXES = ("x", "y", "z")
ReproductionMethod = Literal["frames", "states"]
REPRODUCTION_METHODS: tuple[str, ...] = ("frames", "states")
FRAME_NAMES = ("grasp", "place")  # the assembly's task frames: block A's pose, block B's pose
# One demonstration gives every frame the same (zero) spread, so nothing tells the model
# which frame matters when: at least two layouts are needed, more to generalise.
MIN_DEMOS = 2
MIN_ROWS_PER_DEMO = 2
# A frame matrix this ill-conditioned loses more than half of float64's digits in A^-1 (p - b).
MAX_FRAME_CONDITION = 1e8


@dataclass(frozen=True, eq=False)  # arrays have no truth value: frames compare by identity
class Frame:
    """A task parameter: ``rotation`` A (3, 3; a rotation or any invertible linear map) and
    ``origin`` b (3,), both in the robot's base frame. Points map as ``p = A X + b``."""

    rotation: np.ndarray
    origin: np.ndarray
    _kron: np.ndarray = field(init=False, repr=False)  # A kron A, see rotate_covariances

    def __post_init__(self) -> None:
        a = np.array(self.rotation, dtype=float)
        b = np.array(self.origin, dtype=float)
        if a.shape != (SPACE_DIM, SPACE_DIM):
            raise ValueError(f"frame rotation must be {SPACE_DIM}x{SPACE_DIM}, got shape {a.shape}")
        if b.shape != (SPACE_DIM,):
            raise ValueError(f"frame origin must have shape ({SPACE_DIM},), got {b.shape}")
        if not (np.isfinite(a).all() and np.isfinite(b).all()):
            raise ValueError("frame rotation or origin contains NaN or inf")
        cond = float(np.linalg.cond(a))
        if not cond < MAX_FRAME_CONDITION:
            raise ValueError(f"frame rotation is singular (condition number {cond:.3g})")
        a.flags.writeable = b.flags.writeable = False  # a frozen frame stays what it was
        object.__setattr__(self, "rotation", a)
        object.__setattr__(self, "origin", b)
        object.__setattr__(self, "_kron", np.kron(a, a))

    @classmethod
    def planar(cls, origin: Sequence[float] | np.ndarray, yaw: float) -> Frame:
        """A frame at ``origin`` turned by ``yaw`` (rad) about the base z axis."""
        c, s = math.cos(yaw), math.sin(yaw)
        return cls(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.asarray(origin))

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """Base-frame points (N, 3) seen from this frame: ``A^-1 (p - b)``."""
        return np.linalg.solve(self.rotation, (np.asarray(points, dtype=float) - self.origin).T).T

    def rotate_covariances(self, covariances: np.ndarray) -> np.ndarray:
        """Covariances (N, 3, 3) given in this frame, in the base frame: ``A S A^T``."""
        # As one (N, 9) x (9, 9) product with A kron A (vec(A S A^T) = (A kron A) vec(S)):
        # a third of the cost of two broadcast matmuls over N small matrices.
        n = covariances.shape[0]
        return (covariances.reshape(n, 9) @ self._kron.T).reshape(n, 3, 3)

    def to_base(self, points: np.ndarray) -> np.ndarray:
        """Points (N, 3) given in this frame, in the base frame: ``A X + b``."""
        return np.asarray(points, dtype=float) @ self.rotation.T + self.origin


@dataclass(frozen=True, eq=False)
class TPDemo:
    """One demonstration: phase ``times`` (N,), hand ``positions`` (N, 3) in the base frame,
    and its task ``frames`` (one per frame name, in the model's order). ``name`` is used in
    errors."""

    name: str
    times: np.ndarray
    positions: np.ndarray
    frames: tuple[Frame, ...]


def frame_variables(frame_names: Sequence[str]) -> tuple[str, ...]:
    """The GMM's variable names: ``("t", "grasp.x", "grasp.y", "grasp.z", "place.x", ..)``."""
    return ("t", *(f"{f}.{ax}" for f in frame_names for ax in AXES))


def to_base_gaussians(
    means: np.ndarray, covariances: np.ndarray, frame: Frame
) -> tuple[np.ndarray, np.ndarray]:
    """Gaussians over ``[t, X]`` (means (K, 4), covariances (K, 4, 4)) given in ``frame``, in
    the base frame: the spatial part moved by ``(A, b)``, time unchanged."""
    a = np.eye(1 + SPACE_DIM)
    a[1:, 1:] = frame.rotation
    mu = means @ a.T
    mu[:, 1:] += frame.origin
    return mu, a @ covariances @ a.T


def product_of_gaussians(
    means: np.ndarray, covariances: np.ndarray, where: str = "product of Gaussians"
) -> tuple[np.ndarray, np.ndarray]:
    """Product of P Gaussians in each of K rows (states or time steps): means (P, K, D),
    covariances (P, K, D, D) to the product's means (K, D) and covariances (K, D, D) (its
    scale, which nothing here uses, is dropped).

    ``Sigma = (sum_j Sigma_j^-1)^-1``, ``mu = Sigma sum_j Sigma_j^-1 mu_j``; ModelError naming
    ``where`` if a covariance is not positive definite."""
    means = np.asarray(means, dtype=float)
    covs = np.asarray(covariances, dtype=float)
    if means.ndim != 3 or covs.shape != (*means.shape, means.shape[-1]):
        raise ValueError(f"{where}: means (P, K, D) and covariances (P, K, D, D) do not fit: "
                         f"{means.shape} and {covs.shape}")
    try:
        np.linalg.cholesky(covs)  # only to refuse a covariance that is not positive definite
    except np.linalg.LinAlgError:
        raise ModelError(where, "a covariance is not positive definite") from None
    # Folded one frame at a time in the Kalman-update form, algebraically the formula above:
    # with G = Sigma_a (Sigma_a + Sigma_b)^-1, the product of a and b is mu_a + G (mu_b - mu_a)
    # and G Sigma_b. One batched inverse per extra frame instead of P + 1 of them: on
    # hundreds of small matrices the per-matrix LAPACK calls are what costs.
    mu, cov = means[0], covs[0]
    for mu_b, cov_b in zip(means[1:], covs[1:], strict=True):
        gain = cov @ np.linalg.inv(cov + cov_b)
        mu = mu + (gain @ (mu_b - mu)[..., None])[..., 0]
        cov = gain @ cov_b
        cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    return mu, cov


class TPGMM:
    """A fitted task-parameterised GMM: one GMM over ``[t, X_1, .., X_P]`` (``params``) read as
    per-frame Gaussians over ``[t, X_j]``."""

    def __init__(self, params: GMMParams, frame_names: Sequence[str]) -> None:
        frame_names = tuple(frame_names)
        if not frame_names or len(set(frame_names)) != len(frame_names):
            raise ModelError("tp-gmm", f"frame names must be distinct and not empty: "
                                       f"{list(frame_names)}")
        expected = frame_variables(frame_names)
        if tuple(params.variables) != expected:
            raise ModelError("tp-gmm", f"variables {list(params.variables)} are not the "
                                       f"stacked frame views {list(expected)}")
        params.check("tp-gmm")
        self.params, self.frame_names = params, frame_names
        dims = np.array([[0, *range(1 + SPACE_DIM * j, 1 + SPACE_DIM * (j + 1))]
                         for j in range(len(frame_names))])  # (P, 4): t and frame j's x, y, z
        self.frame_means = params.means[:, dims].transpose(1, 0, 2)  # (P, K, 4)
        self.frame_covariances = params.covariances[:, dims[:, :, None], dims[:, None, :]
                                                    ].transpose(1, 0, 2, 3)  # (P, K, 4, 4)
        # GMR of each frame's view on time depends on the model only: built once.
        self.frame_regressions = tuple(
            GMR(params.priors, self.frame_means[j], self.frame_covariances[j], in_dims=(0,))
            for j in range(len(frame_names)))

    @classmethod
    def from_params(cls, params: GMMParams) -> TPGMM:
        """From a GMM whose variables are :func:`frame_variables` (a loaded MODEL.json)."""
        names = tuple(dict.fromkeys(v.rpartition(".")[0] for v in params.variables[1:]))
        return cls(params, names)

    @property
    def n_frames(self) -> int:
        return len(self.frame_names)

    @property
    def n_states(self) -> int:
        return self.params.n_states

    def _frames(self, frames: Sequence[Frame] | Mapping[str, Frame]) -> tuple[Frame, ...]:
        if isinstance(frames, Mapping):
            missing = [f for f in self.frame_names if f not in frames]
            extra = [f for f in frames if f not in self.frame_names]
            if missing or extra:
                raise ValueError(f"frames: missing {missing}, unknown {extra}; the model's "
                                 f"frames are {list(self.frame_names)}")
            frames = [frames[f] for f in self.frame_names]
        frames = tuple(frames)
        if len(frames) != self.n_frames:
            raise ValueError(f"got {len(frames)} frames, the model has {self.n_frames} "
                             f"({list(self.frame_names)})")
        for name, frame in zip(self.frame_names, frames, strict=True):
            if not isinstance(frame, Frame):
                raise TypeError(f"frame {name!r} is a {type(frame).__name__}, not a Frame")
        return frames

    def product(
        self, frames: Sequence[Frame] | Mapping[str, Frame]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The product, state by state, of the frames' Gaussians moved into new ``frames``:
        a base-frame GMM over ``[t, x, y, z]``, priors (K,), means (K, 4), covariances
        (K, 4, 4)."""
        moved = [to_base_gaussians(self.frame_means[j], self.frame_covariances[j], f)
                 for j, f in enumerate(self._frames(frames))]
        mu, cov = product_of_gaussians(np.stack([m for m, _ in moved]),
                                       np.stack([c for _, c in moved]), "tp-gmm state product")
        return self.params.priors, mu, cov

    def reproduce(
        self, frames: Sequence[Frame] | Mapping[str, Frame], times: np.ndarray, *,
        method: ReproductionMethod = "frames",
    ) -> tuple[np.ndarray, np.ndarray]:
        """Hand path for new ``frames`` at phases ``times`` (N,): mean (N, 3) in the base frame
        and its covariance (N, 3, 3).

        ``method="frames"`` (the default; pbdlib's TP-GMR): GMR of each frame's view on time,
        moved into its new frame, then the P Gaussians multiplied at every time step.
        ``method="states"`` (the tutorial's other order): the P Gaussians of every state
        multiplied (:meth:`product`), then one GMR. Within a state the two agree (a product
        of joint Gaussians conditioned on t is the product of the conditionals); they differ
        in the state weights (see the module docstring)."""
        if method == "states":
            mean, cov = GMR(*self.product(frames), in_dims=(0,)).predict(times)
            assert cov is not None
            return mean, cov
        if method != "frames":
            raise ValueError(f"method must be one of {REPRODUCTION_METHODS}, got {method!r}")
        moved_means, moved_covs = [], []
        for frame, regression in zip(self._frames(frames), self.frame_regressions, strict=True):
            mu, cov = regression.predict(times)
            assert cov is not None
            moved_means.append(frame.to_base(mu))
            moved_covs.append(frame.rotate_covariances(cov))
        return product_of_gaussians(np.stack(moved_means), np.stack(moved_covs),
                                    "tp-gmr product")


def _check_demo(demo: TPDemo, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    where = demo.name or "unnamed demonstration"
    t = np.asarray(demo.times, dtype=float)
    p = np.asarray(demo.positions, dtype=float)
    if t.ndim != 1 or t.shape[0] < MIN_ROWS_PER_DEMO:
        raise ModelError(where, f"times must be a vector of at least {MIN_ROWS_PER_DEMO} "
                                f"phases, got shape {t.shape}")
    if p.shape != (t.shape[0], SPACE_DIM):
        raise ModelError(where, f"positions must have shape ({t.shape[0]}, {SPACE_DIM}) "
                                f"(one hand position per time), got {p.shape}")
    if not np.isfinite(t).all():
        raise ModelError(where, "times contain NaN or inf")
    if not np.isfinite(p).all():
        raise ModelError(where, "positions contain NaN or inf")
    if len(demo.frames) != n_frames:
        raise ModelError(where, f"has {len(demo.frames)} frames, expected {n_frames}")
    for j, frame in enumerate(demo.frames):
        if not isinstance(frame, Frame):
            raise ModelError(where, f"frame {j} is a {type(frame).__name__}, not a Frame")
    return t, p


def fit_tpgmm(
    demos: Sequence[TPDemo],
    n_states: int = DEFAULT_STATES,
    *,
    frame_names: Sequence[str] = FRAME_NAMES,
    seed: int = 0,
    max_iter: int = MAX_ITER,
    min_iter: int = MIN_ITER,
    tol: float = TOL,
    reg_covar: float = REG_COVAR,
) -> TPGMM:
    """Fit a TP-GMM with ``n_states`` states to ``demos`` (at least :data:`MIN_DEMOS`), each
    seen from its ``frame_names`` frames; EM as :func:`fit_gmm`. Same demonstrations and seed
    give the same model."""
    frame_names = tuple(frame_names)
    if len(demos) < MIN_DEMOS:
        raise ModelError("tp-gmm", f"needs at least {MIN_DEMOS} demonstrations (layouts) to "
                                   f"tell the frames apart, got {len(demos)}")
    rows = []
    for demo in demos:
        t, p = _check_demo(demo, len(frame_names))
        rows.append(np.column_stack([t, *(f.to_local(p) for f in demo.frames)]))
    data = np.concatenate(rows)
    params = fit_gmm(
        data, frame_variables(frame_names), n_states, seed=seed, max_iter=max_iter,
        min_iter=min_iter, tol=tol, reg_covar=reg_covar,
        lineage={"skill_kind": "tp-gmm", "frames": ",".join(frame_names),
                 "n_demos": str(len(demos))},
        demo_ids=[d.name for d in demos],
    )
    return TPGMM(params, frame_names)
