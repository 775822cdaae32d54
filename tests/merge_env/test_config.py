import pytest

from merge_env.config import DEFAULT_TIME, Mode, Outcome, Role, TimeConfig


def test_default_time_steps():
    assert DEFAULT_TIME.dt == 0.1
    assert DEFAULT_TIME.horizon_steps == 30
    assert DEFAULT_TIME.history_steps == 10


def test_custom_time_steps():
    t = TimeConfig(dt=0.2, horizon=4.0, history=0.6)
    assert (t.horizon_steps, t.history_steps) == (20, 3)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"dt": 0.0}, "dt"),
        ({"dt": -0.1}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"horizon": 0.0}, "horizon"),
        ({"history": float("inf")}, "history"),
        ({"horizon": 3.05}, "horizon"),
        ({"history": 1.01}, "history"),
    ],
)
def test_time_config_errors_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"TimeConfig\.{field}"):
        TimeConfig(**kwargs)


def test_time_config_is_frozen():
    with pytest.raises(AttributeError):
        DEFAULT_TIME.dt = 0.2  # type: ignore[misc]


def test_enums():
    assert Mode("replay") is Mode.REPLAY
    assert Outcome("pass") is Outcome.PASS
    assert [r.name for r in Role] == ["HOST", "TARGET", "FRONT"]
