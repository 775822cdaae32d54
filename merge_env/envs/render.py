"""Rendering of ramp-merge scenes: RGB frames, a human window and episode GIFs.

Frames are drawn with numpy (a top-down view of the road band around the host, by default
1,280 px for 100 m: asphalt, lane markings, the ramp lane and its taper, outlined vehicle boxes
with a dark front band, coloured by role: host blue, target red, front green, others grey), on
the road geometry of the episode or case (:func:`merge_env.tracks.road_of_cases`). Like
highway-env's top-down view, without needing highway-env (it is not a dependency of the
package), and fast enough to render every step. ``"human"``
mode shows frames in a matplotlib window. :func:`render_episode_gif` writes a GIF with imageio.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.io import atomic_path
from merge_env.road import RoadGeometry
from merge_env.sim.state import FRONT, HOST, TARGET, SceneState
from merge_env.tracks import Case, road_of_cases

__all__ = ["ROLE_COLORS", "case_frames", "close_human", "render_episode_gif", "render_frame",
           "role_color_hex", "show_human"]

VIEW_M = 100.0
"""Default longitudinal extent of a frame [m]."""
WIDTH_PX = 1280
"""Default frame width [px]."""

ROLE_COLORS: dict[str, tuple[int, int, int]] = {
    "host": (40, 120, 230), "target": (220, 40, 40), "front": (30, 170, 70), "other": (200, 200, 200),
}
"""The one colour legend of every picture, RGB 0-255: the renders, the x-t and closed-loop plots
(:mod:`eval.plots`) and the docs' text all say host blue, target red, front green, others grey."""

COLORS = {
    "grass": (120, 150, 100), "road": (100, 100, 100), "mark": (240, 240, 240),
    **ROLE_COLORS, "outline": (20, 20, 20),
}


def role_color_hex(role: str) -> str:
    """``"#rrggbb"`` of ``role`` (``host``, ``target``, ``front``, ``other``) for matplotlib."""
    r, g, b = ROLE_COLORS[role]
    return f"#{r:02x}{g:02x}{b:02x}"


def render_frame(
    scene: SceneState,
    road: RoadGeometry,
    b: int = 0,
    t: float | None = None,
    view: float = VIEW_M,
    width_px: int = WIDTH_PX,
    scale: float | None = None,
) -> NDArray[np.uint8]:
    """Top-down RGB frame of scenario ``b``, centred on the host.

    At the defaults (1,280 px for 100 m: 12.8 px/m) a car of 4.5 x 1.8 m is a 58 x 23 px box
    with a dark outline and a dark front bumper; the I-80 road band is 1,280 x 192 px.

    Args:
        scene: scene state. road: geometry. b: scenario index. t: time [s] (drawn as a tick bar).
        view: longitudinal extent of the view [m] (default 100 m).
        width_px: image width [px] (default 1,280).
        scale: pixels per metre (default ``width_px / view``).

    Returns:
        ``(H, width_px, 3)`` uint8 image; ``x`` increases to the right, the ramp at the bottom.
    """
    if not 0 <= b < scene.batch_size:
        raise ValueError(f"b: scenario index {b} outside 0..{scene.batch_size - 1}")
    s = width_px / view if scale is None else scale
    y_top = road.left_edge - 2.0
    y_bot = road.merge_edge + road.lane_width + 2.0
    h_px = max(round((y_bot - y_top) * s), 8)
    x0 = float(scene.x[b, HOST]) - 0.5 * view
    img = np.empty((h_px, width_px, 3), np.uint8)
    img[:] = COLORS["grass"]
    xs = x0 + (np.arange(width_px) + 0.5) / s  # world x of each column
    ys = y_top + (np.arange(h_px) + 0.5) / s  # world y of each row
    right = np.maximum(road.right_edge(xs), road.merge_edge)
    on = (ys[:, None] >= road.left_edge) & (ys[:, None] <= right[None, :])
    img[on] = COLORS["road"]
    # lane markings (at least 2 px thick): dashed 3 m / 9 m between main lanes, the ramp line
    # solid upstream of the gore and dashed after it, solid edge lines
    half = max(0.08, 1.0 / s)
    dash = (np.floor(xs / 3.0) % 4 == 0)[None, :]
    for k in range(1, len(road.main_lanes)):
        yl = road.left_edge + k * road.lane_width
        row = np.abs(ys - yl) < half
        img[row[:, None] & dash] = COLORS["mark"]
    row = np.abs(ys - road.merge_edge) < half
    solid = (xs < road.gore)[None, :]
    img[row[:, None] & (solid | dash) & (road.ramp_width(xs) > 0)[None, :]] = COLORS["mark"]
    img[(np.abs(ys - road.left_edge) < half)[:, None] & np.ones((1, width_px), bool)] = COLORS["mark"]
    edge = np.abs(ys[:, None] - right[None, :]) < half
    img[edge] = COLORS["mark"]
    # vehicles
    V = scene.n_vehicles
    for i in range(V):
        if not scene.present[b, i]:
            continue
        role = "host" if i == HOST else "target" if i == TARGET else "front" if i == FRONT else "other"
        xf, yc = float(scene.x[b, i]), float(scene.y[b, i])
        ln, wd = float(scene.length[b, i]), float(scene.width[b, i])
        c0, c1 = int((xf - ln - x0) * s), int(np.ceil((xf - x0) * s))
        r0, r1 = int((yc - wd / 2 - y_top) * s), int(np.ceil((yc + wd / 2 - y_top) * s))
        bw = max(1, round(0.12 * s))  # outline width [px]
        fb = max(2, round(0.35 * s))  # front bumper / windscreen band [px]
        # the box, its inside and its front band in unclipped pixels, each clipped to the image
        # (clipping first let an inside bound go negative, which numpy reads from the far edge:
        # a vehicle at the view's left edge drew a band across the whole frame)
        _fill(img, r0, r1, c0, c1, COLORS["outline"])
        _fill(img, r0 + bw, r1 - bw, c0 + bw, c1 - bw, COLORS[role])
        _fill(img, r0 + bw, r1 - bw, max(c1 - bw - fb, c0 + bw), c1 - bw, COLORS["outline"])
    if t is not None:
        bar = max(2, round(0.25 * s))
        img[:bar, : min(width_px, int(width_px * ((t % 10.0) / 10.0)))] = (255, 255, 0)
    return img


def _fill(img: NDArray[np.uint8], r0: int, r1: int, c0: int, c1: int,
          colour: tuple[int, int, int]) -> None:
    """Paint rows ``r0..r1-1`` x columns ``c0..c1-1`` (pixel bounds that may lie outside the
    image; only the part inside is painted, nothing when the box is empty or outside)."""
    h, w = img.shape[:2]
    r0, r1, c0, c1 = max(r0, 0), min(r1, h), max(c0, 0), min(c1, w)
    if r0 < r1 and c0 < c1:
        img[r0:r1, c0:c1] = colour


_FIG: dict[str, Any] = {}


def show_human(frame: NDArray[np.uint8]) -> None:
    """Show ``frame`` in a matplotlib window (``render_mode="human"``)."""
    # imported here: matplotlib loads only when something is plotted
    import matplotlib.pyplot as plt

    if "im" not in _FIG:
        plt.ion()
        fig, ax = plt.subplots(figsize=(frame.shape[1] / 100, frame.shape[0] / 100 + 0.3))
        ax.set_axis_off()
        _FIG.update(fig=fig, im=ax.imshow(frame))
    else:
        _FIG["im"].set_data(frame)
    _FIG["fig"].canvas.draw_idle()
    plt.pause(0.001)


def close_human() -> None:
    """Close the human-mode window, if any."""
    if "fig" in _FIG:
        # imported here: matplotlib loads only when something is plotted
        import matplotlib.pyplot as plt

        plt.close(_FIG["fig"])
        _FIG.clear()


def case_frames(case: Case, road: RoadGeometry, step: int = 1, **kw: Any) -> list[NDArray[np.uint8]]:
    """Frames of a recorded case (every ``step``-th frame), via :func:`render_frame`."""
    tracks = [case.host, case.target, case.front, *case.others]
    f0 = case.first_frame
    out = []
    for f in range(case.first_frame, case.last_frame + 1, step):
        x = np.full((1, len(tracks)), -1e4)
        y = np.zeros((1, len(tracks)))
        pres = np.zeros((1, len(tracks)), bool)
        for i, tr in enumerate(tracks):
            if tr.first_frame <= f <= tr.last_frame:
                k = f - tr.first_frame
                x[0, i], y[0, i], pres[0, i] = tr.x[k], tr.y[k], True
        sc = SceneState.create(x=x, y=y, v=np.zeros_like(x),
                               length=np.array([[tr.length for tr in tracks]]),
                               width=np.array([[tr.width for tr in tracks]]), present=pres)
        out.append(render_frame(sc, road, t=(f - f0) * case.dt, **kw))
    return out


def render_episode_gif(
    source: Case | Sequence[SceneState] | Sequence[NDArray[np.uint8]],
    path: str | Path,
    road: RoadGeometry | None = None,
    fps: int = 10,
    step: int = 1,
) -> Path:
    """Write a GIF of a whole episode.

    Args:
        source: a :class:`Case`, a sequence of scene states (e.g. an env's recorded frames,
            ``env.frames``), or ready RGB frames.
        path: output ``.gif`` path (written atomically, :func:`merge_env.io.atomic_path`).
        road: geometry (default: a case's own road, :func:`merge_env.tracks.road_of_cases`;
            I-80 for scene states; ignored for ready frames). fps: frames per second.
        step: keep every ``step``-th frame.

    Returns:
        The path written.

    Raises:
        ValueError: for an empty episode or an unsupported source.
    """
    # imported here: imageio loads only when a GIF is written
    import imageio.v2 as imageio

    if isinstance(source, Case):
        road = road_of_cases([source]) if road is None else road
        frames = case_frames(source, road, step=step)
    else:
        seq = list(source)[::step]
        if not seq:
            raise ValueError("source: the episode has no frames")
        if isinstance(seq[0], SceneState):
            road = RoadGeometry.i80() if road is None else road
            frames = [render_frame(sc, road) for sc in seq]  # type: ignore[arg-type]
        elif isinstance(seq[0], np.ndarray):
            frames = [np.asarray(f, np.uint8) for f in seq]
        else:
            raise ValueError(f"source: unsupported frame type {type(seq[0]).__name__}")
    if not frames:
        raise ValueError("source: the episode has no frames")
    path = Path(path)
    buf = io.BytesIO()  # encoded in memory: a full disk fails one plain write, not the encoder
    imageio.mimsave(buf, frames, format="GIF", duration=1.0 / fps, loop=0)
    with atomic_path(path, suffix=".gif") as tmp:  # nothing left under any name on failure
        tmp.write_bytes(buf.getvalue())
    return path
