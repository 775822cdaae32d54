import numpy as np
import pytest

from merge_env.road import OFF_ROAD, RoadGeometry

I80 = RoadGeometry.i80()
W = I80.lane_width


def test_i80_preset_matches_ngsim_section():
    assert I80.main_lanes == (5, 6)
    assert I80.ramp_lane == 7
    assert I80.merge_lane == 6
    assert I80.lane_width == pytest.approx(3.66)
    assert I80.gore == pytest.approx(117.8)
    assert I80.ramp_end == pytest.approx(202.3)
    assert I80.ramp_end - I80.gore == pytest.approx(84.5)
    assert I80.section_length == pytest.approx(505.0)


def test_us101_preset():
    r = RoadGeometry.us101()
    assert r.merge_lane == 5 and r.ramp_lane == 6
    assert r.ramp_end - r.gore == pytest.approx(218.5)


def test_lane_centers_follow_ngsim_numbering():
    np.testing.assert_allclose(I80.lane_center([5, 6, 7]), [4.5 * W, 5.5 * W, 6.5 * W])
    assert I80.merge_edge == pytest.approx(6 * W)
    assert I80.left_edge == pytest.approx(4 * W)


def test_lane_of_points_vectorised():
    x = np.array([150.0, 150.0, 150.0, 150.0, 150.0, 300.0, 240.0])
    y = np.array([4.5 * W, 5.5 * W, 6.5 * W, 7.5 * W, 3.0 * W, 6.2 * W, 6.2 * W])
    # lane 7 at x = 240 is tapered to (275 - 240) / (275 - 202.3) ~ 0.48 lane widths
    np.testing.assert_array_equal(I80.lane_of(x, y), [5, 6, 7, OFF_ROAD, OFF_ROAD, OFF_ROAD, 7])
    # broadcasting: one x, many y
    assert I80.lane_of(100.0, np.array([4.5, 5.5, 6.5]) * W).tolist() == [5, 6, 7]


def test_ramp_width_and_ramp_end():
    np.testing.assert_allclose(
        I80.ramp_width([0.0, 202.3, (202.3 + 275.0) / 2, 275.0, 400.0]), [W, W, W / 2, 0.0, 0.0]
    )
    assert I80.distance_to_ramp_end(200.0) == pytest.approx(2.3)
    assert I80.distance_to_ramp_end(210.0) == pytest.approx(-7.7)
    # a point just past the taper end is off the road, even at the ramp lane's old centre
    assert I80.lane_of(276.0, 6.5 * W) == OFF_ROAD


def test_body_overlaps_lane():
    # a 2 m wide car centred 0.9 m inside lane 7 overlaps lane 6 (its left edge is at 6W - 0.1)
    y = 6 * W + 0.9
    assert bool(I80.body_overlaps_lane(150.0, y, 4.5, 2.0, 6))
    assert bool(I80.body_overlaps_lane(150.0, y, 4.5, 2.0, 7))
    # centred in lane 7: no overlap with lane 6; touching edges do not count
    assert not bool(I80.body_overlaps_lane(150.0, 6.5 * W, 4.5, 2.0, 6))
    assert not bool(I80.body_overlaps_lane(150.0, 6 * W + 1.0, 4.5, 2.0, 6))
    # vectorised over vehicles and lanes
    out = I80.body_overlaps_lane(
        np.array([150.0, 150.0, 150.0]), np.array([5.5, 6.5, 5.7]) * W, 4.5, 1.8, np.array([6, 6, 7])
    )
    assert out.tolist() == [True, False, False]
    # past the taper the ramp lane has no width, so nothing overlaps it
    assert not bool(I80.body_overlaps_lane(290.0, 6.5 * W, 4.5, 2.0, 7))


def test_body_on_road():
    assert bool(I80.body_on_road(150.0, 6.5 * W, 4.5, 2.0))
    assert not bool(I80.body_on_road(150.0, 7 * W, 4.5, 2.0))  # half outside the ramp
    assert not bool(I80.body_on_road(150.0, 4 * W, 4.5, 2.0))  # half left of lane 5
    assert not bool(I80.body_on_road(270.0, 6.5 * W, 4.5, 2.0))  # ramp tapered away
    assert bool(I80.body_on_road(270.0, 5.5 * W, 4.5, 2.0))


def test_lateral_offset():
    np.testing.assert_allclose(I80.lateral_offset([5.5 * W + 0.3, 6.5 * W - 1.0], [6, 7]), [0.3, -1.0])


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"lane_width": 0.0}, "lane_width"),
        ({"lane_width": float("nan")}, "lane_width"),
        ({"main_lanes": ()}, "main_lanes"),
        ({"main_lanes": (0, 1), "ramp_lane": 2}, "main_lanes"),
        ({"main_lanes": (4, 6)}, "main_lanes"),
        ({"ramp_lane": 8}, "ramp_lane"),
        ({"section_length": -1.0}, "section_length"),
        ({"gore": 250.0}, "gore"),
        ({"taper_end": 600.0}, "taper_end"),
    ],
)
def test_geometry_errors_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"RoadGeometry\.{field}"):
        RoadGeometry(**kwargs)
