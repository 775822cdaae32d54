"""Scenario selection for closed-loop runs: episodes chosen by their initial conflict.

Most sampled scenes have no conflict between host and target (the issue that asked for this
counted 17 conflicting seeds in 300), so a study of rare conflicts runs only the **critical** ones:
the scenes whose initial host-target bumper gap (either order; negative: side by side) is at most
``max_gap`` or whose longitudinal time to collision is at most ``max_ttc``, the TTC of
:func:`merge_env.sim.kernels.pair_ttc` with the host projected into the target's lane (it is on
the ramp at the start, so the lateral condition would always say "no conflict").

:class:`ScenarioSet` names a selection; :func:`episode_seeds` gives the simulator seed of every
episode: ``100_000 * seed + i`` for ``all``, the ``i``-th critical seed among the same candidates
for ``critical``.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.config import DEFAULT_TIME, TimeConfig
from merge_env.sim.drivers import DriverPreset
from merge_env.sim.kernels import pair_ttc_rows
from merge_env.sim.sampling import sample_scenarios
from merge_env.sim.state import HOST, TARGET

__all__ = ["MAX_CANDIDATES", "ScenarioFilter", "ScenarioSet", "episode_seeds", "initial_conflict"]

MAX_CANDIDATES = 100_000
"""Candidate seeds scanned at most for a critical selection (the seed block of one run seed)."""

_CHUNK = 2000


class ScenarioSet(str, enum.Enum):
    """Which sampled scenes a run's episodes use."""

    ALL = "all"
    """Every seed in order."""
    CRITICAL = "critical"
    """Only the scenes with an initial conflict (:class:`ScenarioFilter`)."""


@dataclass(frozen=True)
class ScenarioFilter:
    """What makes an initial scene critical.

    Attributes:
        max_gap: largest initial host-target bumper gap, either order [m] (default 0 m: side by
            side at the start).
        max_ttc: largest initial longitudinal host-target time to collision [s] (default 1.5 s).

    The defaults select about 31 % of the ``i80_congested`` scenes, 17 % of ``us101_moderate``'s
    and 44 % of ``free_flow``'s (seeds 0-1999).
    """

    max_gap: float = 0.0
    max_ttc: float = 1.5

    def __post_init__(self) -> None:
        for name in ("max_gap", "max_ttc"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"ScenarioFilter.{name}: must be a finite number, got {v!r}")

    def to_json(self) -> dict[str, Any]:
        """The filter as a JSON-ready dict."""
        return {"max_gap": self.max_gap, "max_ttc": self.max_ttc}


def initial_conflict(
    seeds: Any, preset: str | DriverPreset, time: TimeConfig = DEFAULT_TIME
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(gap (N,), ttc (N,))`` of the initial scenes of ``seeds``: the host-target bumper gap
    (either order, negative while side by side) [m] and the longitudinal TTC [s] (``inf``: not
    closing in), module docstring."""
    sim, _, _ = sample_scenarios(np.asarray(seeds, dtype=np.int64), preset, None, time)
    sc = sim.scene
    hx, tx = sc.x[:, HOST], sc.x[:, TARGET]
    hl, tl = sc.length[:, HOST], sc.length[:, TARGET]
    gap = np.maximum((hx - hl) - tx, (tx - tl) - hx)
    ty = np.ascontiguousarray(sc.y[:, TARGET])
    ttc = pair_ttc_rows(np.ascontiguousarray(hx), ty, np.ascontiguousarray(sc.v[:, HOST]),
                        np.ascontiguousarray(hl), np.ascontiguousarray(sc.width[:, HOST]),
                        np.ascontiguousarray(tx), ty, np.ascontiguousarray(sc.v[:, TARGET]),
                        np.ascontiguousarray(tl), np.ascontiguousarray(sc.width[:, TARGET]))
    return gap, ttc


def episode_seeds(
    n: int,
    seed: int,
    preset: str | DriverPreset,
    scenarios: ScenarioSet | str = ScenarioSet.ALL,
    flt: ScenarioFilter | None = None,
    time: TimeConfig = DEFAULT_TIME,
) -> list[int]:
    """The simulator seeds of episodes ``0..n-1`` of a run with ``seed``.

    Raises:
        ValueError: fewer than ``n`` critical scenes among the :data:`MAX_CANDIDATES` candidates.
    """
    sset = ScenarioSet(scenarios)
    base = 100_000 * int(seed)
    if sset is ScenarioSet.ALL:
        return [base + i for i in range(int(n))]
    f = flt or ScenarioFilter()
    out: list[int] = []
    for lo in range(0, MAX_CANDIDATES, _CHUNK):
        cand = base + np.arange(lo, min(lo + _CHUNK, MAX_CANDIDATES))
        gap, ttc = initial_conflict(cand, preset, time)
        out.extend(int(s) for s in cand[(gap <= f.max_gap) | (ttc <= f.max_ttc)])
        if len(out) >= n:
            return out[: int(n)]
    raise ValueError(
        f"--scenarios critical: only {len(out)} of {MAX_CANDIDATES} candidate scenes are critical "
        f"(gap <= {f.max_gap} m or TTC <= {f.max_ttc} s), {n} asked"
    )
