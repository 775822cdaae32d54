import numpy as np
import pytest

from merge_env.sim.state import DriverState, HostMode, SceneState


def _scene(**kw):
    base = dict(x=[[10.0, 20.0]], y=[[1.0, 2.0]], v=[[5.0, 6.0]], length=4.5, width=1.8)
    base.update(kw)
    return SceneState.create(**base)


def test_create_broadcasts_and_freezes():
    sc = _scene()
    assert sc.x.shape == (1, 2) and sc.length.shape == (1, 2)
    assert sc.present.all() and sc.t.tolist() == [0]
    with pytest.raises(ValueError):
        sc.x[0, 0] = 1.0  # read-only


@pytest.mark.parametrize(
    ("kw", "field"),
    [({"v": [[-1.0, 2.0]]}, "v"), ({"y": [[np.nan, 0.0]]}, "y"), ({"length": 0.0}, "length"),
     ({"x": [1.0, 2.0]}, "x")],
)
def test_create_rejects_bad_values(kw, field):
    with pytest.raises(ValueError, match=f"SceneState.{field}"):
        _scene(**kw)


def test_take_repeats_scenarios():
    sc = _scene().take([0, 0, 0])
    assert sc.batch_size == 3 and np.array_equal(sc.x[2], [10.0, 20.0])
    ds = DriverState.initial(2).take([1, 1, 0])
    assert ds.host_mode.shape == (3,) and (ds.host_mode == HostMode.APPROACH).all()
