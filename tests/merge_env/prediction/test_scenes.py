import numpy as np

from merge_env.prediction.scenes import random_merge_scenes
from merge_env.road import RoadGeometry

ROAD = RoadGeometry.i80()


def test_shapes_and_determinism():
    h, d, p = random_merge_scenes(50, seed=4)
    assert h.shape == (50, 3, 11, 4) and d.shape == (50, 3, 2) and p.shape == (50, 30, 2)
    h2, _, p2 = random_merge_scenes(50, seed=4)
    np.testing.assert_array_equal(h, h2)
    np.testing.assert_array_equal(p, p2)
    assert not np.array_equal(p, random_merge_scenes(50, seed=5)[2])


def test_scenes_are_merge_scenes():
    h, _, p = random_merge_scenes(500, seed=0)
    now = h[:, :, -1]
    assert np.all(ROAD.lane_of(now[:, 0, 0], now[:, 0, 1]) == 7)  # host on the ramp
    assert np.all(ROAD.lane_of(now[:, 1, 0], now[:, 1, 1]) == 6)  # target in the merge lane
    assert np.all(now[:, 2, 0] - now[:, 1, 0] >= 8)  # front ahead of the target
    assert np.all((now[:, 0, 0] >= 130) & (now[:, 0, 0] <= 190))
    # the plan's lateral motion never leaves the band between the two lane centres
    assert np.all(p[..., 1] <= ROAD.lane_center(7) + 0.3 + 1e-9)
    assert np.all(p[..., 1] >= ROAD.lane_center(6) - 1e-9)
    # constant-speed history: positions advance by v * dt
    np.testing.assert_allclose(np.diff(h[..., 0], axis=-1), h[..., 1:, 2] * 0.1, atol=1e-9)
