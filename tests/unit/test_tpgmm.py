"""TP-GMM / TP-GMR (services/learner/tpgmm.py) on synthetic carries from block A to block B:
frames, the product of Gaussians, generalisation to layouts not demonstrated, and errors."""

from __future__ import annotations

import numpy as np
import pytest

from services.learner.gmm import GMMParams, ModelError, fit_gmm
from services.learner.gmr import GMR
from services.learner.tpgmm import (
    TPGMM,
    Frame,
    TPDemo,
    fit_tpgmm,
    frame_variables,
    product_of_gaussians,
    to_base_gaussians,
)

LIFT = 0.12  # m above the blocks
APPROACH = np.array([-0.05, 0.0, LIFT])  # where the carry arrives above B, in B's frame
PHASE = np.linspace(0.0, 1.0, 100)


def carry(a: Frame, b: Frame, s: np.ndarray) -> np.ndarray:
    """The demonstrated motion: straight up from A, a smooth carry to a point above B that is
    fixed in B's frame (so B's yaw matters), straight down onto B."""
    up = a.origin + [0.0, 0.0, LIFT]
    above = b.to_base(APPROACH[None])[0]
    col = s[:, None]
    lift = up * np.clip(col / 0.25, 0, 1) + a.origin * (1 - np.clip(col / 0.25, 0, 1))
    u = np.clip((col - 0.25) / 0.5, 0, 1)
    u = 3 * u**2 - 2 * u**3
    move = up + u * (above - up)
    v = np.clip((col - 0.75) / 0.25, 0, 1)
    down = above + v * (b.origin - above)
    return np.where(col < 0.25, lift, np.where(col < 0.75, move, down))


def layout(rng: np.random.Generator) -> tuple[Frame, Frame]:
    a = Frame.planar([0.6 + rng.uniform(-0.1, 0.1), 0.3 + rng.uniform(-0.1, 0.1), 0.0],
                     rng.uniform(-0.3, 0.3))
    b = Frame.planar([0.6 + rng.uniform(-0.1, 0.1), -0.2 + rng.uniform(-0.1, 0.1), 0.0],
                     rng.uniform(-0.3, 0.3))
    return a, b


def demos(n: int = 8, seed: int = 4, noise: float = 5e-4) -> list[TPDemo]:
    rng = np.random.default_rng(seed)
    out = []
    for m in range(n):
        a, b = layout(rng)
        path = carry(a, b, PHASE) + noise * rng.normal(size=(PHASE.size, 3))
        out.append(TPDemo(f"demo {m}", PHASE, path, (a, b)))
    return out


@pytest.fixture(scope="module")
def training() -> list[TPDemo]:
    return demos()


@pytest.fixture(scope="module")
def model(training: list[TPDemo]) -> TPGMM:
    return fit_tpgmm(training, 5, seed=0)


def held_out(n: int = 4, seed: int = 11) -> list[tuple[Frame, Frame]]:
    """New layouts; the last one has B 20 cm beyond the demonstrated range and turned 0.5 rad."""
    rng = np.random.default_rng(seed)
    out = [layout(rng) for _ in range(n - 1)]
    a, b = layout(rng)
    out.append((a, Frame.planar(b.origin + [0.0, -0.2, 0.0], 0.5)))
    return out


def _mm(x: np.ndarray) -> float:
    return float(1e3 * np.linalg.norm(x, axis=-1).max())


# --------------------------------------------------------------------------- frames


def test_frame_round_trip_and_planar_axes() -> None:
    rng = np.random.default_rng(0)
    affine = Frame(rng.normal(size=(3, 3)) + 2 * np.eye(3), rng.normal(size=3))
    yawed = Frame.planar([0.5, -0.2, 0.1], 0.7)
    p = rng.normal(size=(50, 3))
    for f in (affine, yawed):
        np.testing.assert_allclose(f.to_base(f.to_local(p)), p, atol=1e-12)
        np.testing.assert_allclose(f.to_local(f.to_base(p)), p, atol=1e-12)
        np.testing.assert_allclose(f.to_local(f.origin[None]), 0.0, atol=1e-15)
        g = rng.normal(size=(5, 3, 3))
        np.testing.assert_allclose(f.rotate_covariances(g), f.rotation @ g @ f.rotation.T,
                                   atol=1e-12)
    # The planar frame's local x axis points at the yaw in the base xy plane; z stays up.
    np.testing.assert_allclose(yawed.to_base(np.array([[1.0, 0, 0], [0, 0, 1.0]])) - yawed.origin,
                               [[np.cos(0.7), np.sin(0.7), 0.0], [0.0, 0.0, 1.0]], atol=1e-15)


def test_gaussians_move_into_the_base_frame_time_unchanged() -> None:
    rng = np.random.default_rng(1)
    f = Frame(rng.normal(size=(3, 3)) + 2 * np.eye(3), rng.normal(size=3))
    means = rng.normal(size=(4, 4))
    g = rng.normal(size=(4, 4, 4))
    covs = g @ np.swapaxes(g, 1, 2) + 0.1 * np.eye(4)
    mu, cov = to_base_gaussians(means, covs, f)
    np.testing.assert_allclose(mu[:, 0], means[:, 0])
    np.testing.assert_allclose(mu[:, 1:], f.to_base(means[:, 1:]), atol=1e-12)
    for k in range(4):
        big_a = np.block([[np.eye(1), np.zeros((1, 3))], [np.zeros((3, 1)), f.rotation]])
        np.testing.assert_allclose(cov[k], big_a @ covs[k] @ big_a.T, atol=1e-12)


def test_product_of_two_gaussians_is_the_closed_form() -> None:
    # 1-D: precision-weighted mean, harmonic variance.
    mu, cov = product_of_gaussians(np.array([[[1.0]], [[4.0]]]),
                                   np.array([[[[2.0]]], [[[0.5]]]]))
    assert cov[0, 0, 0] == pytest.approx(2.0 * 0.5 / 2.5)
    assert mu[0, 0] == pytest.approx((1.0 * 0.5 + 4.0 * 2.0) / 2.5)
    # n-D, three factors: the closed form with explicit inverses, and the product's log density
    # differs from the sum of the factors' log densities by a constant.
    rng = np.random.default_rng(2)
    means = rng.normal(size=(3, 3, 4))
    g = rng.normal(size=(3, 3, 4, 4))
    covs = g @ np.swapaxes(g, -1, -2) + 0.2 * np.eye(4)
    mu, cov = product_of_gaussians(means, covs)
    for k in range(3):
        precisions = [np.linalg.inv(covs[j, k]) for j in range(3)]
        closed_cov = np.linalg.inv(sum(precisions))
        np.testing.assert_allclose(cov[k], closed_cov, atol=1e-12)
        np.testing.assert_allclose(
            mu[k], closed_cov @ sum(p @ means[j, k] for j, p in enumerate(precisions)), atol=1e-12)

    def log_quad(x: np.ndarray, m: np.ndarray, c: np.ndarray) -> np.ndarray:
        d = x - m
        return -0.5 * np.einsum("ni,ij,nj->n", d, np.linalg.inv(c), d)

    x = rng.normal(size=(20, 4))
    for k in range(3):
        gap = sum(log_quad(x, means[j, k], covs[j, k]) for j in range(3)) - log_quad(
            x, mu[k], cov[k])
        np.testing.assert_allclose(gap, gap[0], atol=1e-9)


# --------------------------------------------------------------------------- generalisation


def test_reproduction_for_new_layouts_starts_at_a_and_ends_at_b(model: TPGMM) -> None:
    for a, b in held_out():
        mean, cov = model.reproduce((a, b), PHASE)
        assert mean.shape == (100, 3) and cov.shape == (100, 3, 3)
        assert _mm(mean[0] - a.origin) < 3.0
        assert _mm(mean[-1] - b.origin) < 3.0
        # The approach into B, seen from B, is the demonstrated one (B's yaw carried along).
        truth = carry(a, b, PHASE)
        assert _mm(b.to_local(mean[80:]) - b.to_local(truth[80:])) < 5.0


def test_tp_generalises_where_a_base_frame_gmr_cannot(
    model: TPGMM, training: list[TPDemo]
) -> None:
    rows = np.concatenate([np.column_stack([d.times, d.positions]) for d in training])
    plain = GMR.from_params(fit_gmm(rows, ("t", "x", "y", "z"), 5, seed=0))
    a, b = held_out()[-1]  # B 20 cm beyond the demonstrated range
    tp_mean, _ = model.reproduce((a, b), PHASE)
    plain_mean, _ = plain.predict(PHASE)
    assert _mm(tp_mean[-1] - b.origin) < 3.0
    assert _mm(plain_mean[-1] - b.origin) > 150.0  # it goes where B used to be


def test_frame_order_product_is_no_worse_than_state_product(training: list[TPDemo]) -> None:
    """The default order (GMR in each frame, then the product) against the state product
    followed by one GMR, over the held-out layouts and 5 to 8 states."""
    worst = {"frames": 0.0, "states": 0.0}
    for k in (5, 6, 8):
        tp = fit_tpgmm(training, k, seed=0)
        for a, b in held_out():
            for method in worst:
                mean, _ = tp.reproduce((a, b), PHASE, method=method)  # type: ignore[arg-type]
                worst[method] = max(worst[method], _mm(mean[0] - a.origin),
                                    _mm(mean[-1] - b.origin))
    assert worst["frames"] < 20.0
    assert worst["frames"] <= worst["states"]


def test_one_layout_reproduces_the_demonstrations_mean() -> None:
    rng = np.random.default_rng(5)
    a, b = layout(rng)
    same = [TPDemo(f"demo {m}", PHASE, carry(a, b, PHASE) + 5e-4 * rng.normal(size=(100, 3)),
                   (a, b)) for m in range(6)]
    tp = fit_tpgmm(same, 8, seed=0)
    target = np.mean([d.positions for d in same], axis=0)
    for method in ("frames", "states"):
        mean, cov = tp.reproduce((a, b), PHASE, method=method)  # type: ignore[arg-type]
        assert float(1e3 * np.sqrt(((mean - target) ** 2).sum(axis=1).mean())) < 4.0
        assert _mm(mean[[0, -1]] - target[[0, -1]]) < 3.0
        assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_training_layouts_start_and_end_where_their_demonstrations_did(
    model: TPGMM, training: list[TPDemo]
) -> None:
    for d in training:
        mean, _ = model.reproduce(d.frames, PHASE)
        assert _mm(mean[[0, -1]] - d.positions[[0, -1]]) < 3.0


def test_uncertainty_is_small_at_the_blocks_and_larger_in_the_carry(model: TPGMM) -> None:
    a, b = held_out()[0]
    _, cov = model.reproduce((a, b), PHASE)
    spread = np.sqrt(np.trace(cov, axis1=1, axis2=2))
    assert spread[0] < 0.2 * spread[50] and spread[-1] < 0.2 * spread[50]


def test_queries_are_vectorised_and_frames_may_be_named(model: TPGMM) -> None:
    a, b = held_out()[1]
    mean, cov = model.reproduce((a, b), PHASE)
    one_mean, one_cov = model.reproduce({"place": b, "grasp": a}, PHASE[37:38])
    np.testing.assert_allclose(one_mean[0], mean[37], atol=1e-12)
    np.testing.assert_allclose(one_cov[0], cov[37], atol=1e-15)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    np.testing.assert_array_equal(cov, np.swapaxes(cov, 1, 2))


def test_model_survives_its_json_file(model: TPGMM) -> None:
    again = TPGMM.from_params(GMMParams.from_json_obj(model.params.to_json_obj("carry")))
    assert again.frame_names == ("grasp", "place")
    a, b = held_out()[0]
    np.testing.assert_array_equal(again.reproduce((a, b), PHASE)[0],
                                  model.reproduce((a, b), PHASE)[0])


def test_same_demonstrations_and_seed_give_the_same_model(training: list[TPDemo]) -> None:
    one, two = fit_tpgmm(training, 5, seed=3), fit_tpgmm(training, 5, seed=3)
    np.testing.assert_array_equal(one.params.means, two.params.means)
    assert one.params.variables == frame_variables(("grasp", "place"))


# --------------------------------------------------------------------------- errors


def test_singular_or_malformed_frames_are_refused() -> None:
    with pytest.raises(ValueError, match="singular"):
        Frame(np.diag([1.0, 1.0, 0.0]), np.zeros(3))
    with pytest.raises(ValueError, match="rotation must be 3x3"):
        Frame(np.eye(2), np.zeros(3))
    with pytest.raises(ValueError, match="origin must have shape"):
        Frame(np.eye(3), np.zeros(2))
    with pytest.raises(ValueError, match="NaN or inf"):
        Frame(np.eye(3), [0.0, np.nan, 0.0])


def test_bad_demonstrations_are_named(training: list[TPDemo]) -> None:
    good = training[0]
    with pytest.raises(ModelError, match="at least 2 demonstrations"):
        fit_tpgmm([good])
    cases = [
        (TPDemo("short", PHASE[:1], good.positions[:1], good.frames), "times must be a vector"),
        (TPDemo("flat", PHASE, good.positions[:, :2], good.frames), "positions must have shape"),
        (TPDemo("nan", PHASE, np.where(PHASE[:, None] > 0.5, np.nan, good.positions),
                good.frames), "positions contain NaN"),
        (TPDemo("inf t", np.where(PHASE > 0.5, np.inf, PHASE), good.positions, good.frames),
         "times contain NaN"),
        (TPDemo("one frame", PHASE, good.positions, good.frames[:1]), "has 1 frames, expected 2"),
        (TPDemo("raw", PHASE, good.positions, (good.frames[0], (np.eye(3), np.zeros(3)))),
         "frame 1 is a tuple"),
    ]
    for bad, message in cases:
        with pytest.raises(ModelError, match=message) as err:
            fit_tpgmm([good, bad])
        assert str(err.value).startswith(bad.name)
    with pytest.raises(ValueError, match="n_states must be in"):
        fit_tpgmm(training[:2], 500)


def test_bad_reproduction_requests_are_named(model: TPGMM) -> None:
    a, b = held_out()[0]
    with pytest.raises(ValueError, match="got 1 frames, the model has 2"):
        model.reproduce((a,), PHASE)
    with pytest.raises(ValueError, match=r"missing \['place'\], unknown \['B'\]"):
        model.reproduce({"grasp": a, "B": b}, PHASE)
    with pytest.raises(TypeError, match="frame 'place' is a tuple"):
        model.reproduce((a, (np.eye(3), np.zeros(3))), PHASE)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="method must be one of"):
        model.reproduce((a, b), PHASE, method="joint")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="queries contain NaN"):
        model.reproduce((a, b), np.array([0.0, np.nan]))


def test_a_model_that_is_not_stacked_frame_views_is_refused(model: TPGMM) -> None:
    p = model.params
    renamed = GMMParams(("t", *(f"v{i}" for i in range(6))), p.priors, p.means, p.covariances)
    with pytest.raises(ModelError, match="not the stacked frame views"):
        TPGMM(renamed, ("grasp", "place"))
    with pytest.raises(ModelError, match="distinct"):
        TPGMM(p, ("grasp", "grasp"))
    with pytest.raises(ModelError, match="not positive definite"):
        product_of_gaussians(np.zeros((2, 1, 2)), np.zeros((2, 1, 2, 2)))
