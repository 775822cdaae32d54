"""Plots: files written, artists present, reliability curve known answers."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure

from eval.plots import (
    plot_probability_vs_criticality,
    plot_reliability,
    plot_xt,
    plot_xt_sample,
    reliability_curve,
)
from merge_env.prediction.labelling import build_samples
from merge_env.road import RoadGeometry

_spec = importlib.util.spec_from_file_location(
    "_lab_tests", Path(__file__).parents[1] / "merge_env" / "prediction" / "test_labelling.py"
)
_mod = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_mod)


@pytest.fixture(scope="module")
def samples():
    return build_samples([_mod.make_case("yield", "y")], RoadGeometry.i80())


def test_xt_diagram(samples, tmp_path):
    path = tmp_path / "xt.png"
    fig = plot_xt(samples, 10, probs=[0.1, 0.6, 0.2, 0.1], predictor_name="toy", path=path)
    fig2 = plot_xt_sample(samples, 3, probs={"a": [0.1, 0.6, 0.2, 0.1], "b": [0.25] * 4})
    assert any("0.60 / 0.25" in ln.get_label() for ln in fig2.axes[0].get_lines())
    assert isinstance(fig, Figure) and path.stat().st_size > 1000
    ax = fig.axes[0]
    labels = [line.get_label() for line in ax.get_lines()]
    assert sum("P = " in lab for lab in labels) == 4
    assert any("[gt]" in lab for lab in labels)
    # prototype lines carry the prototypes' data
    proto = next(line for line in ax.get_lines() if "yield_mild" in line.get_label())
    np.testing.assert_array_equal(proto.get_ydata(), samples.queries.prototypes[10, 1])
    with pytest.raises(ValueError, match="probs"):
        plot_xt(samples, 0, probs=[0.5, 0.5])
    with pytest.raises(ValueError, match="index"):
        plot_xt(samples, 10_000)


def test_probability_vs_criticality(tmp_path):
    path = tmp_path / "pc.png"
    cr = np.array([0.2, 0.5, 0.9, 1.4])
    fig = plot_probability_vs_criticality(
        {"conservative": [0.05, 0.25, 0.4, 0.3], "non-defensive": [0.4, 0.3, 0.25, 0.05]},
        1, cr, pattern_names=["ys", "ym", "pm", "ps"], path=path,
    )  # fmt: skip
    assert path.exists()
    lines = [
        ln for ln in fig.axes[0].get_lines() if ln.get_label() in ("conservative", "non-defensive")
    ]
    assert len(lines) == 2
    np.testing.assert_array_equal(lines[0].get_xdata(), cr)
    with pytest.raises(ValueError, match="gt"):
        plot_probability_vs_criticality([0.25] * 4, 7, cr)


def test_probability_vs_criticality_test_set(samples, tmp_path):
    q = samples.queries
    n, m = q.n_samples, q.n_patterns
    onehot_more = np.eye(m)[np.minimum(samples.gt + 1, m - 1)]  # mass on the next pattern
    fig = plot_probability_vs_criticality(
        {"truth": np.eye(m)[samples.gt], "next": onehot_more}, samples.gt, q.criticality,
        title="set", path=tmp_path / "set.png",
    )  # fmt: skip
    lines = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
    x, y = np.asarray(lines["truth"].get_xdata()), np.asarray(lines["truth"].get_ydata())
    assert y[x == 0][0] == 1.0 and np.all(y[x != 0] == 0)
    xn, yn = np.asarray(lines["next"].get_xdata()), np.asarray(lines["next"].get_ydata())
    assert np.all(yn[xn < 0] == 0)  # no mass on less critical patterns
    assert fig.axes[0].get_title() == "set" and n > 0


def test_reliability_curve_known_answer():
    probs = np.array([[0.9, 0.1], [0.9, 0.1], [0.1, 0.9], [0.5, 0.5]])
    gt = np.array([0, 1, 1, 0])
    rc = reliability_curve(probs, gt, n_bins=2)
    # bin [0, 0.5): 0.1 x3 -> outcomes 0 (s0 p1), 1 (s1 p1), 0 (s2 p0): freq 1/3
    assert rc["count"].tolist() == [3, 5]
    assert rc["freq"][0] == pytest.approx(1 / 3)
    assert rc["mean_pred"][0] == pytest.approx(0.1)
    assert rc["freq"][1] == pytest.approx(3 / 5)


def test_reliability_plot_on_given_axes(tmp_path):
    fig0 = Figure()
    ax = fig0.add_subplot(1, 1, 1)
    rng = np.random.default_rng(0)
    p = rng.dirichlet(np.ones(4), 500)
    gt = np.array([rng.choice(4, p=row) for row in p])
    fig = plot_reliability({"calibrated": p}, gt, ax=ax, path=tmp_path / "rel.png")
    assert fig is fig0 and (tmp_path / "rel.png").exists()
    line = next(ln for ln in ax.get_lines() if ln.get_label() == "calibrated")
    # a calibrated forecast lies near the diagonal (count-weighted), a sharpened one does not
    rc = reliability_curve(p, gt)
    ok = rc["count"] > 0
    dev = np.abs(rc["mean_pred"] - rc["freq"])[ok]
    assert np.average(dev, weights=rc["count"][ok]) < 0.03
    sharp = p**4 / (p**4).sum(axis=1, keepdims=True)
    rs = reliability_curve(sharp, gt)
    ok = rs["count"] > 0
    assert np.average(np.abs(rs["mean_pred"] - rs["freq"])[ok], weights=rs["count"][ok]) > 0.05
    np.testing.assert_allclose(line.get_xdata(), rc["mean_pred"][rc["count"] > 0])


def test_xt_diagram_uses_the_render_colours_of_host_and_target(samples):
    """One colour legend: the x-t diagram draws host and target in the renders' colours (the
    host was dark grey and the target blue, while renders draw the host blue, the target red)."""
    from matplotlib.colors import to_hex

    from merge_env.envs.render import COLORS, role_color_hex

    fig = plot_xt(samples, 10)
    colour = {ln.get_label(): to_hex(ln.get_color()) for ln in fig.axes[0].get_lines()}
    assert colour["host history"] == colour["host plan"] == role_color_hex("host") == "#2878e6"
    assert colour["target history"] == role_color_hex("target") == "#dc2828"
    assert role_color_hex("front") == "#1eaa46"  # the text's "front green"
    assert tuple(int(role_color_hex("host")[i:i + 2], 16) for i in (1, 3, 5)) == COLORS["host"]
