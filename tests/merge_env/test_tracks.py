import numpy as np
import pytest

from merge_env.config import Outcome
from merge_env.tracks import MAX_SPEED, Case, Track


def make_track(vid=1, first=100, n=50, x0=0.0, v=10.0, y=20.0, lane=6, **over):
    frames = np.arange(first, first + n)
    t = np.arange(n) * 0.1
    kw = dict(
        vehicle_id=vid,
        frames=frames,
        x=x0 + v * t,
        y=np.full(n, y),
        v=np.full(n, v),
        a=np.zeros(n),
        lane=np.full(n, lane),
        length=4.5,
        width=1.8,
    )
    kw.update(over)
    return Track(**kw)


def make_case(**over):
    kw = dict(
        case_id="c1",
        host=make_track(1, x0=20.0, y=23.8, lane=7),
        target=make_track(2, x0=0.0),
        front=make_track(3, x0=40.0),
        merge_frame=130,
        interaction_start=110,
        outcome="yield",
    )
    kw.update(over)
    return Case(**kw)


def test_track_basic_access():
    tr = make_track()
    assert tr.n_frames == 50 and tr.first_frame == 100 and tr.last_frame == 149
    assert tr.covers(100, 149) and not tr.covers(99, 120)
    np.testing.assert_array_equal(tr.index([100, 149]), [0, 49])
    sub = tr.window(110, 119)
    assert sub.n_frames == 10 and sub.x[0] == pytest.approx(tr.x[10])
    assert tr.states().shape == (50, 4)
    assert tr.equals(make_track()) and not tr.equals(make_track(v=11.0))
    with pytest.raises(KeyError):
        tr.index(150)


def test_track_arrays_are_read_only_copies():
    x = np.arange(5.0)
    tr = make_track(n=5, x=x)
    x[0] = 99.0
    assert tr.x[0] == 0.0
    with pytest.raises(ValueError):
        tr.x[0] = 1.0


@pytest.mark.parametrize(
    ("over", "match"),
    [
        ({"x": np.zeros(49)}, r"x: expected shape \(50,\)"),
        ({"a": np.zeros((50, 1))}, r"a: expected shape"),
        ({"frames": np.r_[np.arange(100, 120), np.arange(121, 151)]}, r"frames: must be consecutive.*119"),
        ({"frames": np.arange(149, 99, -1)}, r"frames: must be consecutive"),
        ({"y": np.r_[np.zeros(10), np.nan, np.zeros(39)]}, r"y: non-finite value at frame 110"),
        ({"v": np.r_[np.full(5, 10.0), MAX_SPEED + 1, np.full(44, 10.0)]}, r"v: impossible speed.*frame 105"),
        ({"v": np.r_[np.full(5, 10.0), -1.0, np.full(44, 10.0)]}, r"v: impossible speed"),
        ({"length": 0.0}, r"length: must be positive \[m\], got 0\.0"),
        ({"width": float("nan")}, r"width: must be positive \[m\], got nan"),
    ],
)
def test_track_errors_name_field_and_vehicle(over, match):
    with pytest.raises(ValueError, match=r"Track\(vehicle_id=1\)\." + match):
        make_track(**over)


def test_empty_track_rejected():
    e = np.array([])
    with pytest.raises(ValueError, match="at least one frame"):
        Track(1, e, e, e, e, e, e, 4.5, 1.8)


def test_case_roles_and_states():
    c = make_case()
    assert c.outcome is Outcome.YIELD
    assert c.first_frame == 100 and c.last_frame == 149 and c.n_frames == 50
    assert c.role_states().shape == (3, 50, 4)
    assert c.equals(make_case()) and not c.equals(make_case(outcome="pass"))
    assert dict(c.meta) == {}


@pytest.mark.parametrize(
    ("over", "match"),
    [
        ({"case_id": ""}, r"Case\.case_id"),
        ({"target": make_track(2, first=101, n=49)}, r"\.target: must cover the host's frames 100\.\.149"),
        ({"front": make_track(3, n=40)}, r"\.front: must cover"),
        ({"front": make_track(2)}, r"must be distinct vehicles"),
        ({"host": "not a track"}, r"\.host: must be a Track"),
        ({"others": (make_track(9, first=90, n=20),)}, r"others\[0\] \(vehicle 9\)"),
        ({"merge_frame": 150}, r"\.merge_frame: 150 outside"),
        ({"interaction_start": 131}, r"\.interaction_start: 131"),
        ({"interaction_start": 99}, r"\.interaction_start"),
        ({"dt": 0.0}, r"^Case\('c1'\)\.dt: must be positive \[s\], got 0\.0$"),
    ],
)
def test_case_errors_name_the_field(over, match):
    with pytest.raises(ValueError, match=match):
        make_case(**over)


def test_case_bad_outcome():
    with pytest.raises(ValueError):
        make_case(outcome="crash")


def test_case_meta_is_read_only():
    c = make_case(meta={"seed": 3})
    assert c.meta["seed"] == 3
    with pytest.raises(TypeError):
        c.meta["seed"] = 4  # type: ignore[index]


def test_road_of_cases_from_metadata() -> None:
    from merge_env.road import RoadGeometry
    from merge_env.tracks import road_of_cases

    def case(meta):
        return make_case(meta=meta)

    assert road_of_cases([case({"road": "us101"})]) == RoadGeometry.us101()
    assert road_of_cases([case({"road": "us101"})], "us101") == RoadGeometry.us101()
    with pytest.raises(ValueError, match="'i80' was requested but the cases' metadata says road 'us101'"):
        road_of_cases([case({"road": "us101"})], "i80")
    with pytest.raises(ValueError, match="several roads"):
        road_of_cases([case({"road": "us101"}), case({"road": "i80"})])
    with pytest.raises(ValueError, match="names no road; pass --road"):
        road_of_cases([case({})])
    with pytest.raises(ValueError, match="'commonroad', not a preset"):
        road_of_cases([case({"road": "commonroad"})])
    assert road_of_cases([case({"road": "commonroad"})], "free_flow") == RoadGeometry.free_flow()
    with pytest.raises(ValueError, match="unknown road 'mars'"):
        road_of_cases([case({})], "mars")


def test_road_of_cases_carrying_their_own_geometry() -> None:
    from merge_env.road import RoadGeometry
    from merge_env.tracks import road_of_cases

    scene = RoadGeometry(gore=100.7, ramp_end=243.2, taper_end=270.0, ramp_start=20.0,
                         section_length=400.0, name="commonroad")
    meta = {"road": "commonroad", **scene.to_meta()}
    assert RoadGeometry.from_meta(meta) == scene
    assert road_of_cases([make_case(meta=meta), make_case(meta=dict(meta))]) == scene
    with pytest.raises(ValueError, match="'us101' was requested but the cases carry their own"):
        road_of_cases([make_case(meta=meta)], "us101")
    other = {**meta, "road_gore": 120.0}
    with pytest.raises(ValueError, match=r"several commonroad road geometries .*gore 100\.7 vs 120"):
        road_of_cases([make_case(meta=meta), make_case(meta=other)])
    with pytest.raises(ValueError, match="incomplete, missing road_taper_end"):
        road_of_cases([make_case(meta={k: v for k, v in meta.items() if k != "road_taper_end"})])
