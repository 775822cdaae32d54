"""The predictor family (predictors/family.py): transforms on known answers, the estimator habits,
names through the registry, and mixing with the oracle in closed loop."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from eval import planners
from eval.closed_loop import ORACLE, run_episode
from eval.metrics import brier_decomposition
from eval.study import QUICK, StudyConfig
from predictors import registry
from predictors.base import NotFittedError
from predictors.baselines import ConstantVelocityPredictor
from predictors.conformance import make_synthetic_samples
from predictors.family import (
    STANDARD_TRANSFORMS,
    FamilyMember,
    Transform,
    TruthRequiredError,
    apply_transform,
    family_specs,
    parse_member,
    predict_with_truth,
)
from predictors.registry import make_seeded


@pytest.fixture(scope="module")
def samples():
    return make_synthetic_samples(12, 6, seed=3)


@pytest.fixture(scope="module")
def cv(samples):
    return ConstantVelocityPredictor().fit(samples)


P = np.array([[0.4, 0.3, 0.2, 0.1], [0.1, 0.2, 0.3, 0.4]])
CR = np.array([[0.0, 1.0, 2.0, 3.0], [3.0, 2.0, 1.0, 0.0]])


def t(text: str) -> Transform:
    return Transform.parse(text)


def test_transforms_on_hand_computed_answers() -> None:
    np.testing.assert_allclose(apply_transform(P, CR, t("temp:1")), P, rtol=1e-14)
    sq = np.sqrt(P)
    np.testing.assert_allclose(apply_transform(P, CR, t("temp:2")), sq / sq.sum(1, keepdims=True), rtol=1e-12)
    # half the mass to the least critical pattern (index 0 in row 0, index 3 in row 1)
    np.testing.assert_allclose(
        apply_transform(P, CR, t("shift:-0.5")), [[0.7, 0.15, 0.1, 0.05], [0.05, 0.1, 0.15, 0.7]]
    )
    np.testing.assert_allclose(
        apply_transform(P, CR, t("shift:0.5")), [[0.2, 0.15, 0.1, 0.55], [0.55, 0.1, 0.15, 0.2]]
    )
    np.testing.assert_allclose(apply_transform(P, CR, t("mix_uniform:0.5")), 0.5 * P + 0.125)
    # bias: p_j exp(b u_j), u = (0, 1/3, 2/3, 1) in row 0
    w = P[0] * np.exp(3.0 * np.array([0, 1 / 3, 2 / 3, 1]))
    np.testing.assert_allclose(apply_transform(P, CR, t("bias:3"))[0], w / w.sum(), rtol=1e-12)
    # a row whose patterns are equally critical has no direction: shift and bias leave it alone
    flat = np.ones((1, 4))
    for text in ("shift:-0.7", "bias:5"):
        np.testing.assert_allclose(apply_transform(P[:1], flat, t(text)), P[:1])
    with pytest.raises(TruthRequiredError):
        apply_transform(P, CR, t("mix_oracle:0.5"))


def test_parsing_and_bad_values() -> None:
    assert parse_member("hmm+shift:-0.3+temp:2") == ("hmm", (t("shift:-0.3"), t("temp:2")))
    for bad, msg in [
        ("hmm+temp:0", "temperature must be > 0"), ("hmm+shift:1.5", r"\[-1, 1\]"),
        ("hmm+mix_uniform:-0.1", r"\[0, 1\]"), ("hmm+warp:1", "unknown kind 'warp'"),
        ("hmm+temp", "KIND:VALUE"), ("hmm+temp:x", "not a number"), ("+temp:2", "BASE"),
        ("hmm+mix_oracle:0.5+temp:2", "must be the last"), ("hmm+temp:nan", "finite"),
    ]:  # fmt: skip
        with pytest.raises(ValueError, match=msg):
            registry.make(bad)
    with pytest.raises(ValueError, match="unknown predictor 'nope'"):
        registry.make("nope+temp:2")
    specs = family_specs(["cv", "hmm"])
    assert len(specs) == 22 and specs[0] == "cv+temp:1"


def test_estimator_habits_fit_through_and_registry(samples) -> None:
    m = registry.make("cv+temp:2", scale=1.5)
    assert isinstance(m, FamilyMember) and m.name == "cv+temp:2"
    params = m.get_params()
    assert set(params) == {"estimator", "transforms"} and params["transforms"] == "temp:2"
    assert params["estimator"].scale == 1.5
    with pytest.raises(NotFittedError):
        m.predict_proba(samples.queries)
    assert m.fit(samples) is m
    assert m.estimator.scale_ == 1.5  # the wrapped estimator was fitted
    fresh = ConstantVelocityPredictor().fit(samples)
    m2 = registry.make("cv+temp:1").fit(samples)
    np.testing.assert_allclose(m2.predict_proba(samples.queries), fresh.predict_proba(samples.queries), rtol=1e-12)
    with pytest.raises(ValueError, match="not saved"):
        m.save("x.npz")
    # the factory takes the base's hyperparameters
    assert "random_state" in inspect.signature(registry.get_factory("hmm+shift:-0.3")).parameters


def test_rows_stay_distributions(samples, cv) -> None:
    q = samples.queries
    for text in ("temp:0.2", "temp:5", "shift:-1", "shift:1", "bias:-8", "bias:8",
                 "mix_uniform:1", "shift:0.3+temp:0.5+bias:-2"):  # fmt: skip
        p = FamilyMember.from_fitted(cv, text).predict_proba(q)
        assert p.shape == (q.n_samples, q.n_patterns) and np.all(p >= 0)
        np.testing.assert_allclose(p.sum(1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(FamilyMember.from_fitted(cv, "mix_uniform:1").predict_proba(q), 0.25)


def test_shift_toward_less_critical_raises_d_and_lowers_c(samples, cv) -> None:
    q, gt, cr = samples.queries, samples.gt, samples.queries.criticality
    base = brier_decomposition(cv.predict_proba(q), gt, cr)
    for text in ("shift:-0.3", "bias:-3"):
        s = brier_decomposition(FamilyMember.from_fitted(cv, text).predict_proba(q), gt, cr)
        assert s["D"] > base["D"] and s["C"] < base["C"], text
    for text in ("shift:0.3", "bias:3"):
        s = brier_decomposition(FamilyMember.from_fitted(cv, text).predict_proba(q), gt, cr)
        assert s["C"] > base["C"] and s["D"] < base["D"], text


def test_mix_oracle_needs_the_truth(samples, cv) -> None:
    q, gt = samples.queries, samples.gt
    m = FamilyMember.from_fitted(cv, "mix_oracle:0.25")
    with pytest.raises(TruthRequiredError, match="mixes with the truth"):
        m.predict_proba(q)
    p = predict_with_truth(m, q, gt)
    want = 0.75 * cv.predict_proba(q)
    want[np.arange(len(gt)), gt] += 0.25
    np.testing.assert_allclose(p, want, rtol=1e-12)
    np.testing.assert_allclose(predict_with_truth(cv, q, gt), cv.predict_proba(q))  # others ignore it
    assert m.truth_free() is cv


def test_mix_oracle_one_acts_as_the_oracle_in_closed_loop(cv) -> None:
    # cv is fitted on synthetic samples with the default patterns, as the closed loop uses
    member = FamilyMember.from_fitted(cv, "mix_oracle:1")
    for seed in (3, 5):
        a = run_episode(planners.make("risk"), ORACLE, seed=seed)
        b = run_episode(planners.make("risk"), member, seed=seed)
        assert [d["chosen"] for d in a.decisions] == [d["chosen"] for d in b.decisions]
        assert all(d["label"] == "consistent" for d in b.decisions)
        np.testing.assert_allclose(b.decisions[0]["probs"], a.decisions[0]["probs"])


def test_study_families_span_c_and_d_at_least_threefold(samples) -> None:
    # the requirement of the family: >= 24 members whose offline C and D each vary by at
    # least 3x. Measured on a fixed held-out set with the bases trained as the study trains them
    # (make_seeded): C 0.0027 .. 0.1954 (73x), D 0.0002 .. 0.0998 (592x) over the 33 default
    # members; per base C 33x / 14x / 53x and D 592x / 20x / 23x (cv / hmm / irl).
    held_out = make_synthetic_samples(20, 6, seed=4)
    q, gt, cr = held_out.queries, held_out.gt, held_out.queries.criticality
    default, quick = StudyConfig().members, QUICK["members"]
    assert len(default) == 33 and len(quick) == 24
    bases = {parse_member(s)[0] for s in (*default, *quick)}
    assert bases == {"cv", "hmm", "irl"}
    fitted = {b: make_seeded(b, 0).fit(samples) for b in sorted(bases)}

    def c_and_d(spec: str) -> tuple[float, float]:
        base, transforms = parse_member(spec)
        p = predict_with_truth(FamilyMember.from_fitted(fitted[base], transforms), q, gt)
        s = brier_decomposition(p, gt, cr)
        return float(s["C"]), float(s["D"])

    values = {s: c_and_d(s) for s in dict.fromkeys((*default, *quick))}
    groups = {"default": default, "quick": quick,
              **{b: [f"{b}+{t}" for t in STANDARD_TRANSFORMS] for b in bases}}
    # within each base too (the spread is the transforms', not the bases' differences), and
    # without the oracle mixtures (which lower C and D together): a deployable prediction's
    # over- and under-estimation of the threat moves C and D on its own
    for name, specs in groups.items():
        for subset in (specs, [s for s in specs if "mix_oracle" not in s]):
            c, d = np.array([values[s] for s in subset]).T
            assert c.min() > 0 and d.min() > 0, name
            assert c.max() / c.min() >= 3.0 and d.max() / d.min() >= 3.0, (name, c, d)
