"""GMM fitting, the model file and the wire message; choosing the number of states."""

from __future__ import annotations

import json

import numpy as np
import pytest

from protocol.codec import decode, encode
from services.learner.gmm import GMMParams, ModelError, fit_gmm
from services.learner.resample import DemoArrays, stack
from services.learner.select_states import select_states


def _known_mixture(n: int = 4000, seed: int = 0):
    rng = np.random.default_rng(seed)
    weights = np.array([0.5, 0.3, 0.2])
    means = np.array([[0.0, 0.0, 0.0], [5.0, 2.0, -1.0], [10.0, -3.0, 2.0]])
    covs = np.array([
        [[1.0, 0.5, 0.0], [0.5, 1.0, 0.2], [0.0, 0.2, 0.5]],
        [[0.5, -0.2, 0.0], [-0.2, 0.8, 0.0], [0.0, 0.0, 0.3]],
        [[0.8, 0.0, 0.3], [0.0, 0.4, 0.0], [0.3, 0.0, 1.0]],
    ])
    labels = rng.choice(3, size=n, p=weights)
    x = np.empty((n, 3))
    for k in range(3):
        idx = labels == k
        x[idx] = rng.multivariate_normal(means[k], covs[k], idx.sum())
    return x, weights, means, covs


def _demos(m: int = 3, n: int = 80, seed: int = 0) -> list[DemoArrays]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(m):
        t = np.linspace(0, 2 + 0.2 * i, n)
        u = t / t[-1]
        q = np.stack([np.sin(np.pi * u) * (1 + 0.05 * i), np.cos(2 * np.pi * u), u**2], axis=1)
        out.append(DemoArrays(f"d{i}", t, q + 0.01 * rng.normal(size=q.shape), ("a", "b", "c")))
    return out


def test_recovers_a_known_mixture() -> None:
    x, weights, means, covs = _known_mixture()
    p = fit_gmm(x, ("t", "y", "z"), 3, seed=1)
    order = np.argsort(p.means[:, 0])  # the true states are ordered along the first axis
    np.testing.assert_allclose(p.priors[order], weights, atol=0.03)
    np.testing.assert_allclose(p.means[order], means, atol=0.1)
    np.testing.assert_allclose(p.covariances[order], covs, atol=0.12)
    assert p.fit.converged and 1 <= p.fit.n_iter <= 100
    assert np.isfinite(p.fit.log_likelihood) and np.isfinite(p.fit.bic)
    # BIC = -2 LL + n_params log N, n_params = (K-1) + K D + K D (D+1) / 2.
    n_params = 2 + 3 * 3 + 3 * 6
    assert p.fit.bic == pytest.approx(-2 * p.fit.log_likelihood + n_params * np.log(len(x)))


def test_same_data_and_seed_give_the_same_model() -> None:
    s = stack(_demos())
    a = fit_gmm(s.data, s.variables, 5, seed=7)
    b = fit_gmm(s.data, s.variables, 5, seed=7)
    np.testing.assert_array_equal(a.priors, b.priors)
    np.testing.assert_array_equal(a.means, b.means)
    np.testing.assert_array_equal(a.covariances, b.covariances)
    assert a.fit == b.fit


def test_several_demos_one_model_and_lineage() -> None:
    s = stack(_demos(4))
    p = fit_gmm(s.data, s.variables, 5, seed=0, lineage={"arm": "right"}, demo_ids=s.names)
    assert p.n_states == 5 and p.dim == 4 and p.variables == ("t", "a", "b", "c")
    assert p.lineage["n_rows"] == "400" and p.lineage["arm"] == "right"
    assert p.lineage["reg_covar"] == "1e-06" and p.lineage["seed"] == "0"
    assert p.demo_ids == ("d0", "d1", "d2", "d3")
    p.check()
    assert np.all(np.linalg.eigvalsh(p.covariances) > 0)


def test_at_least_five_em_steps() -> None:
    """The thesis' nbMinSteps = 5, even where sklearn alone stops at once (many states on a
    single short demonstration)."""
    s = stack(_demos(1, 60))
    for k in (1, 12, 20):
        p = fit_gmm(s.data, s.variables, k, seed=0)
        assert 5 <= p.fit.n_iter <= 100, (k, p.fit)
    assert fit_gmm(s.data, s.variables, 1, min_iter=0).fit.n_iter < 5


def test_refuses_impossible_fits() -> None:
    with pytest.raises(ValueError, match="n_states"):
        fit_gmm(np.zeros((3, 2)), ("t", "q"), 5)
    with pytest.raises(ValueError, match="NaN"):
        fit_gmm(np.full((10, 2), np.nan), ("t", "q"), 1)


def test_model_file_round_trip_is_exact(tmp_path) -> None:
    s = stack(_demos())
    p = fit_gmm(s.data, s.variables, 4, seed=0, lineage={"time_basis": "normalised"})
    path = tmp_path / "MODEL.json"
    p.save(path, skill="assembly")
    obj = json.loads(path.read_text())
    for key in ("variables", "priors", "means", "covariances", "n_states", "fit", "lineage"):
        assert key in obj
    assert set(obj["fit"]) == {"log_likelihood", "iterations", "converged", "bic"}
    assert obj["skill"] == "assembly" and obj["n_states"] == 4
    q = GMMParams.load(path)
    np.testing.assert_array_equal(q.priors, p.priors)
    np.testing.assert_array_equal(q.means, p.means)
    np.testing.assert_array_equal(q.covariances, p.covariances)
    assert q.fit == p.fit and q.lineage == p.lineage and q.variables == p.variables
    assert not list(tmp_path.glob("*.tmp"))


def test_skill_model_message_round_trip() -> None:
    s = stack(_demos())
    p = fit_gmm(s.data, s.variables, 3, seed=0, demo_ids=("x", "y"))
    msg = decode(encode(p.to_skill_model("assembly")), type(p.to_skill_model("assembly")))
    q = GMMParams.from_skill_model(msg)
    np.testing.assert_array_equal(q.covariances, p.covariances)
    assert msg.fit.n_iter == p.fit.n_iter and msg.demo_ids == ["x", "y"]
    bad = p.to_skill_model("assembly")
    covs = p.covariances.copy()
    covs[0] = -np.eye(4)
    from protocol.arrays import NDArray

    bad.covariances = NDArray.of(covs)
    with pytest.raises(ModelError, match="'assembly'.*state 0 is not positive definite"):
        GMMParams.from_skill_model(bad)


def _write(path, obj) -> None:
    path.write_text(json.dumps(obj))


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (lambda o: o.pop("covariances"), "missing 'covariances'"),
        (lambda o: o.__setitem__("covariances", [[[1.0, 0.0], [0.0, -1.0]]]), "state 0 is not positive definite"),
        (lambda o: o.__setitem__("covariances", [[[1.0, 2.0], [2.0, 1.0]]]), "not positive definite"),
        (lambda o: o.__setitem__("covariances", [[[1.0, 0.5], [0.0, 1.0]]]), "not symmetric"),
        (lambda o: o.__setitem__("priors", [0.5]), "sum to 1"),
        (lambda o: o.__setitem__("means", [[0.0, 0.0, 0.0]]), "means must have shape 1x2"),
        (lambda o: o.__setitem__("n_states", 2), "n_states 2 does not match"),
        (lambda o: o.__setitem__("priors", ["x"]), "must be numbers"),
        (lambda o: o.__setitem__("format", "other"), "format"),
    ],
)
def test_loading_refuses_bad_models(tmp_path, mutate, reason) -> None:
    good = {"variables": ["t", "q"], "n_states": 1, "priors": [1.0], "means": [[0.0, 0.0]],
            "covariances": [[[1.0, 0.0], [0.0, 1.0]]], "fit": {}, "lineage": {}}
    path = tmp_path / "m.json"
    _write(path, good)
    GMMParams.load(path)  # the unmutated one is fine
    mutate(good)
    _write(path, good)
    with pytest.raises(ModelError) as info:
        GMMParams.load(path)
    assert str(path) in str(info.value) and reason in str(info.value)


def test_loading_refuses_unparsable_or_missing_files(tmp_path) -> None:
    path = tmp_path / "broken.json"
    path.write_text('{"variables": ["t", "q"], "priors": [1.0')
    with pytest.raises(ModelError, match=r"broken\.json: not valid JSON"):
        GMMParams.load(path)
    with pytest.raises(ModelError, match=r"nope\.json: cannot read"):
        GMMParams.load(tmp_path / "nope.json")
    path.write_text("[1, 2]")
    with pytest.raises(ModelError, match="not a JSON object"):
        GMMParams.load(path)


def test_select_states_table_and_bic_choice() -> None:
    s = stack(_demos(3, 60))
    sel = select_states(s, range(1, 7), seed=0)
    assert [r.n_states for r in sel.scores] == [1, 2, 3, 4, 5, 6]
    assert sel.best == min(sel.scores, key=lambda r: r.bic).n_states
    assert sel.model.n_states == sel.best
    # The trade-off the thesis shows: one state is a straight line (no jerk, poor fit).
    one = sel.scores[0]
    assert one.m3 < 1e-6 and one.m1 > min(r.m1 for r in sel.scores)
    assert all(r.gmr_ms > 0 for r in sel.scores)
    table = sel.table()
    assert "BIC" in table and "M1" in table and "M3" in table and f"chosen K = {sel.best}" in table
    assert len(table.splitlines()) == 6 + 3
    trade = select_states(s, range(1, 7), criterion="tradeoff", tolerance=0.1)
    best_m1 = min(r.m1 for r in trade.scores)
    chosen = next(r for r in trade.scores if r.n_states == trade.best)
    assert chosen.m1 <= best_m1 * 1.1 + 1e-12
    assert all(r.m1 > best_m1 * 1.1 for r in trade.scores if r.n_states < trade.best)
