"""Registry: names, registration, third-party entry points and model-file dispatch."""

from __future__ import annotations

import numpy as np
import pytest

from predictors import registry
from predictors.baselines import ConstantVelocityPredictor, UniformPredictor
from predictors.conformance import check_predictor, make_synthetic_samples

BUILTINS = {"uniform", "cv", "hmm", "mdn", "irl"}


def test_builtins_are_available_and_made_by_name() -> None:
    assert BUILTINS <= set(registry.available())
    assert isinstance(registry.make("uniform"), UniformPredictor)
    cv = registry.make("cv", scale=2.0)
    assert isinstance(cv, ConstantVelocityPredictor) and cv.scale == 2.0
    with pytest.raises(ValueError, match=r"unknown predictor 'nope'.*uniform"):
        registry.make("nope")


def test_register_and_unregister() -> None:
    registry.register("my_uniform", UniformPredictor)
    try:
        assert "my_uniform" in registry.available()
        assert isinstance(registry.make("my_uniform"), UniformPredictor)
        with pytest.raises(ValueError, match="already registered"):
            registry.register("my_uniform", UniformPredictor)
        with pytest.raises(ValueError, match="already registered"):
            registry.register("hmm", UniformPredictor)
        registry.register("my_uniform", ConstantVelocityPredictor, overwrite=True)
        assert isinstance(registry.make("my_uniform"), ConstantVelocityPredictor)
    finally:
        registry.unregister("my_uniform")
    assert "my_uniform" not in registry.available()
    with pytest.raises(ValueError, match="callable"):
        registry.register("bad", 42)  # type: ignore[arg-type]
    registry.register("not_a_predictor", lambda: object())
    try:
        with pytest.raises(ValueError, match="not a ReactionPredictor"):
            registry.make("not_a_predictor")
    finally:
        registry.unregister("not_a_predictor")


PLUGIN = '''
import numpy as np
from predictors.base import ReactionPredictor


class AggressivePredictor(ReactionPredictor):
    """Puts twice the weight on each more aggressive pattern."""

    kind = "aggressive"

    def __init__(self, base: float = 2.0, random_state: int = 0):
        self.base = base
        self.random_state = random_state

    def _fit(self, train):
        self.n_train_ = len(train)

    def _predict_log_scores(self, queries):
        j = np.arange(queries.n_patterns)
        return np.broadcast_to(j * np.log(self.base), (queries.n_samples, queries.n_patterns)).copy()

    def _get_state(self):
        return {}, {"n_train": self.n_train_}

    def _set_state(self, arrays, extra):
        self.n_train_ = extra["n_train"]
'''


@pytest.fixture
def plugin_on_path(install_distribution):
    """A third-party distribution installed on sys.path: module + dist-info with entry points."""
    install_distribution(
        "mb_plugin_mod", PLUGIN,
        "[mergebench.predictors]\naggressive = mb_plugin_mod:AggressivePredictor\n"
        "broken = mb_plugin_mod:DoesNotExist\n",
    )


def test_third_party_entry_point_is_found_by_name(plugin_on_path, tmp_path) -> None:
    assert "aggressive" in registry.available()
    model = registry.make("aggressive", base=3.0)
    assert type(model).__name__ == "AggressivePredictor"
    train = make_synthetic_samples(3, 4, seed=1)
    p = model.fit(train).predict_proba(train.queries)
    assert np.allclose(p[0], np.array([1, 3, 9, 27]) / 40)
    # saved plug-in models load through the registry by their kind
    path = model.save(tmp_path / "agg.npz")
    again = registry.load_model(path)
    assert type(again).__name__ == "AggressivePredictor" and again.base == 3.0
    assert np.array_equal(again.predict_proba(train.queries), p)
    check_predictor("aggressive")
    with pytest.raises(ValueError, match="failed to load"):
        registry.make("broken")


def test_entry_point_discovery_is_dynamic(monkeypatch) -> None:
    """Monkeypatched entry_points (no files): the registry asks importlib.metadata each time."""
    from importlib import metadata

    ep = metadata.EntryPoint("uni2", "predictors.baselines:UniformPredictor", registry.ENTRY_POINT_GROUP)
    real = metadata.entry_points

    def fake(**kw):
        if kw.get("group") == registry.ENTRY_POINT_GROUP:
            return metadata.EntryPoints([ep])
        return real(**kw)

    monkeypatch.setattr(metadata, "entry_points", fake)
    assert "uni2" in registry.available()
    assert isinstance(registry.make("uni2"), UniformPredictor)


def test_load_model_dispatches_on_kind(tmp_path) -> None:
    train = make_synthetic_samples(4, 4, seed=2)
    for model in (UniformPredictor(), ConstantVelocityPredictor()):
        path = model.fit(train).save(tmp_path / f"{model.kind}.npz")
        loaded = registry.load_model(path)
        assert type(loaded) is type(model)
        assert np.array_equal(loaded.predict_proba(train.queries), model.predict_proba(train.queries))


def test_plugin_class_missing_part_of_the_contract_gets_a_clear_message() -> None:
    from predictors.base import ReactionPredictor

    class NoPredict(ReactionPredictor):
        kind = "no_predict"

        def _fit(self, train):
            pass

    class Hidden(ReactionPredictor):
        kind = "hidden"

        def __init__(self, alpha=1.0):
            self._alpha = alpha

        def _fit(self, train):
            pass

        def _predict_log_scores(self, queries):
            return np.zeros((queries.n_samples, queries.n_patterns))

    for name, cls in (("t_no_predict", NoPredict), ("t_hidden", Hidden), ("t_str", str)):
        registry.register(name, cls)
    try:
        with pytest.raises(ValueError, match=r"NoPredict does not implement _predict_log_scores\(self, queries\)"):
            registry.make("t_no_predict")
        with pytest.raises(ValueError, match="does not keep each __init__ argument under its own name"):
            registry.make("t_hidden")
        with pytest.raises(ValueError, match=r"not a subclass of predictors\.base\.ReactionPredictor"):
            registry.make("t_str")
    finally:
        for name in ("t_no_predict", "t_hidden", "t_str"):
            registry.unregister(name)


def test_make_seeded_passes_the_seed_where_the_factory_takes_one() -> None:
    """The one "make a predictor with a seed" (train, evaluate, bench, study)."""
    assert registry.make_seeded("hmm", 7).random_state == 7
    assert registry.make_seeded("hmm", 7, random_state=3).random_state == 3  # an explicit one wins
    assert registry.make_seeded("hmm+temp:2", 5).estimator.random_state == 5  # a family member: its base's
    assert registry.make_seeded("hmm", None).random_state == registry.make("hmm").random_state

    def unseeded() -> UniformPredictor:  # a plug-in factory without random_state
        return UniformPredictor(random_state=11)

    registry.register("my_unseeded", unseeded)
    try:
        assert registry.make_seeded("my_unseeded", 7).random_state == 11  # not passed, no TypeError
        with pytest.raises(TypeError):
            registry.make("my_unseeded", random_state=7)
    finally:
        registry.unregister("my_unseeded")
    with pytest.raises(ValueError, match="unknown predictor"):
        registry.make_seeded("nope", 1)
