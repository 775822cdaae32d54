import imageio.v2 as imageio
import numpy as np
import pytest

from merge_env.envs.gym_env import RampMergeEnv
from merge_env.envs.parallel_env import RampMergeParallelEnv
from merge_env.envs.render import COLORS, render_episode_gif, render_frame
from merge_env.sim.simulator import simulate_case
from merge_env.sim.state import SceneState


def test_rgb_array_frame_shows_host_and_target():
    env = RampMergeParallelEnv(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    colours = {tuple(c) for c in frame.reshape(-1, 3)}
    assert COLORS["host"] in colours and COLORS["road"] in colours


def test_planted_vehicle_drawn_where_it_is():
    from merge_env.road import RoadGeometry

    road = RoadGeometry.i80()
    sc = SceneState.create(x=[[150.0]], y=[[float(road.lane_center(7))]], v=[[0.0]], length=5.0, width=2.0)
    img = render_frame(sc, road, view=100.0, width_px=500)  # 5 px per m, host centred
    _rows, cols = np.nonzero((img == COLORS["host"]).all(axis=-1))
    assert 250 - 26 <= cols.min() and cols.max() <= 250  # body spans x in [145, 150] m
    assert cols.max() - cols.min() >= 20


@pytest.mark.parametrize("front_px", [0.3, 1.0, 1.7, -0.5])
def test_vehicle_at_the_left_edge_draws_no_band(front_px):
    """Issue 24: a vehicle whose front was within a pixel of the view's left edge drew a black
    band over the whole width of the frame (an inside bound below 0 read from the far edge)."""
    from merge_env.road import RoadGeometry

    road = RoadGeometry.i80()
    s = 12.8  # the default 1,280 px for 100 m
    host_x = 200.0
    other_x = host_x - 50.0 + front_px / s  # its front front_px pixels right of the left edge
    lane6 = float(road.lane_center(6))
    sc = SceneState.create(x=[[host_x, 120.0, 260.0, other_x]],
                           y=[[float(road.lane_center(7)), lane6, lane6, lane6]],
                           v=[[0.0] * 4], length=4.5, width=1.8)
    img = render_frame(sc, road)
    y_top = road.left_edge - 2.0
    row = int((lane6 - y_top) * s)  # the middle row of the target lane
    dark = (img[row] == COLORS["outline"]).all(axis=-1)
    grey = (img[row] == COLORS["other"]).all(axis=-1)
    # only the few columns of the vehicle's front at the left edge are drawn, nowhere else
    assert not dark[4:].any() and not grey[4:].any()
    assert (img[row, 4:] == COLORS["road"]).all(axis=-1).sum() > 1200


def test_gif_of_case_and_of_env_episode(tmp_path):
    case, _ = simulate_case(2)
    p = render_episode_gif(case, tmp_path / "case.gif", step=10)
    frames = imageio.mimread(p)
    assert len(frames) == len(range(case.first_frame, case.last_frame + 1, 10))
    env = RampMergeEnv(render_mode="rgb_array")
    env.reset(seed=1)
    shots = [env.render()]
    for _ in range(5):
        env.step(np.zeros(2, np.float32))
        shots.append(env.render())
    p2 = render_episode_gif(shots, tmp_path / "env.gif")
    assert len(imageio.mimread(p2)) == 6
    p3 = render_episode_gif(env.episode_frames, tmp_path / "scenes.gif", road=env.road)
    assert len(imageio.mimread(p3)) == 6
    with pytest.raises(ValueError, match="no frames"):
        render_episode_gif([], tmp_path / "empty.gif")


def test_human_mode_updates_a_window_headless():
    import matplotlib

    matplotlib.use("Agg")
    env = RampMergeParallelEnv(render_mode="human")
    env.reset(seed=0)
    assert env.render() is None
    from merge_env.envs import render as R

    assert "im" in R._FIG
    env.close()
    assert "im" not in R._FIG


def test_case_gif_is_readable_and_on_the_cases_road(tmp_path):
    """At least 1,200 px wide, each role a box of tens of pixels, drawn on the case's own road
    (us101 case: the host sits on asphalt; with the I-80 geometry its lane would be grass)."""
    from merge_env.road import RoadGeometry
    from merge_env.sim.simulator import simulate_cases

    cases, _ = simulate_cases(range(3), preset="us101_moderate")
    case = cases[0]
    p = render_episode_gif(case, tmp_path / "c.gif", step=case.n_frames)  # the first frame
    frame = np.asarray(imageio.mimread(p)[0])[..., :3]
    assert frame.shape[1] >= 1200 and frame.shape[0] >= 150
    for role in ("host", "target", "front"):
        rows, cols = np.nonzero((frame == COLORS[role]).all(axis=-1))
        assert cols.max() - cols.min() + 1 >= 40, role  # a 4+ m car: 40+ px long
        assert rows.max() - rows.min() + 1 >= 15, role  # 1.6+ m wide: 15+ px
    rows, cols = np.nonzero((frame == COLORS["host"]).all(axis=-1))
    ring = frame[rows.min() - 6 : rows.max() + 7, cols.min() - 6 : cols.max() + 7]
    assert not (ring == COLORS["grass"]).all(axis=-1).any()  # on the road
    i80 = render_frame(_scene_of(case), RoadGeometry.i80())
    assert (i80 == COLORS["grass"]).all(axis=-1).any()  # the wrong road: grass in view


def _scene_of(case):
    """The case's host, target and front at its first frame."""
    tracks = [case.host, case.target, case.front]
    return SceneState.create(
        x=[[tr.x[0] for tr in tracks]], y=[[tr.y[0] for tr in tracks]], v=[[0.0] * 3],
        length=[[tr.length for tr in tracks]], width=[[tr.width for tr in tracks]],
    )  # fmt: skip
