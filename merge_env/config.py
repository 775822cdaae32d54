"""Frozen, typed configuration shared by the whole package.

Every quantity is in SI units (m, s, m/s, m/s^2) unless a field's docstring says otherwise.
Configs validate themselves: call :meth:`validate` (constructors of the core types do) and a
``ValueError`` names the offending field.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

__all__ = [
    "DEFAULT_TIME",
    "LIMITS",
    "N_NEIGHBOURS",
    "OBS_DIM",
    "OBS_EGO",
    "OBS_NEIGHBOURS",
    "OBS_NEIGHBOUR_WIDTH",
    "OBS_PARTNERS",
    "OBS_PARTNER_WIDTH",
    "OBS_ROAD",
    "Limits",
    "Mode",
    "Outcome",
    "Role",
    "TimeConfig",
]


@dataclass(frozen=True)
class Limits:
    """Upper bounds (inclusive) of the size-like inputs, checked before any work: the memory and
    processes a run takes grow with these, so a mistyped value is an error, not an exhausted
    machine (docs/cli.md lists them per flag).

    Attributes:
        cases: cases a ``simulate`` / ``generate`` / ``calibrate`` run makes.
        shard_size: simulation attempts per shard (one shard is held in memory).
        workers: local worker processes (also capped at the number of units of work).
        seed: run seeds (``2**63 - 1``, numpy's int64).
        bootstrap: bootstrap resamples of ``evaluate``.
        episodes: closed-loop episodes per pair.
        trials: calibration trials.
    """

    cases: int = 10_000_000
    shard_size: int = 10_000
    workers: int = 256
    seed: int = 2**63 - 1
    bootstrap: int = 100_000
    episodes: int = 1_000_000
    trials: int = 100_000


LIMITS = Limits()
"""The bounds every command and API checks."""

PROB_SUM_TOL = 1e-6
"""Tolerance on ``|sum_j P_j - 1|`` and on negative probabilities of a predictor's rows (the
metrics' and :func:`merge_env.prediction.whatif.what_if`'s check)."""


class Mode(str, enum.Enum):
    """How an environment produces the vehicles it does not control."""

    REPLAY = "replay"
    """Vehicles follow a recorded case; controlled agents leave the log at reset."""
    SIMULATE = "simulate"
    """Initial conditions and traffic are drawn from distributions."""


class Outcome(str, enum.Enum):
    """Outcome of a merge interaction, seen from the target vehicle."""

    YIELD = "yield"
    """The target ends behind the host (it let the host in)."""
    PASS = "pass"
    """The target ends ahead of the host (the host merged behind it)."""


class Role(enum.IntEnum):
    """Index of a vehicle role along the role axis of sample arrays."""

    HOST = 0
    TARGET = 1
    FRONT = 2


def _require(cond: bool, cls: str, field: str, msg: str) -> None:
    if not cond:
        raise ValueError(f"{cls}.{field}: {msg}")


@dataclass(frozen=True)
class TimeConfig:
    """Time discretisation of simulation, samples and prediction.

    Attributes:
        dt: simulation and sampling step [s] (NGSIM records at 10 Hz, so 0.1).
        horizon: prediction horizon T_h [s] (the paper uses 3 s).
        history: length of the history window given to predictors [s].
    """

    dt: float = 0.1
    horizon: float = 3.0
    history: float = 1.0

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the field if the configuration is unusable."""

        for name in ("dt", "horizon", "history"):
            val = getattr(self, name)
            _require(
                isinstance(val, (int, float)) and math.isfinite(val) and val > 0,
                "TimeConfig",
                name,
                f"must be a finite positive number of seconds, got {val!r}",
            )
        for name in ("horizon", "history"):
            steps = getattr(self, name) / self.dt
            _require(
                abs(steps - round(steps)) < 1e-9,
                "TimeConfig",
                name,
                f"must be a whole number of steps of dt={self.dt} s, got {getattr(self, name)} s",
            )

    @property
    def horizon_steps(self) -> int:
        """Number of future steps T = horizon / dt (30 by default)."""
        return round(self.horizon / self.dt)

    @property
    def history_steps(self) -> int:
        """Number of history steps H = history / dt (10 by default)."""
        return round(self.history / self.dt)


DEFAULT_TIME = TimeConfig()


# ---------------------------------------------------------------- observation layout
# The agents' observation vector (the env card in merge_env.envs.parallel_env lists each entry):
# declared here, in the core, because the simulator's kernels write it and the envs read it.
OBS_EGO = 0
"""Offset of the ego block: x - ramp end, y - merge edge, speed, acceleration, lateral speed (5)."""
OBS_PARTNERS = 5
"""Offset of the two partner blocks (the other agent, then the target's front vehicle)."""
OBS_PARTNER_WIDTH = 5
"""Entries per partner block: dx, dy, dv, a, present."""
OBS_NEIGHBOURS = OBS_PARTNERS + 2 * OBS_PARTNER_WIDTH
"""Offset of the neighbour blocks (the others nearest by ``|dx|``)."""
N_NEIGHBOURS = 4
"""Neighbour blocks in an observation."""
OBS_NEIGHBOUR_WIDTH = 4
"""Entries per neighbour block: dx, dy, dv, present."""
OBS_ROAD = OBS_NEIGHBOURS + N_NEIGHBOURS * OBS_NEIGHBOUR_WIDTH
"""Offset of the road block: x - gore, ramp width at x, in the merge lane (0/1), elapsed
fraction of the time limit (4)."""
OBS_DIM = OBS_ROAD + 4
"""Length of an observation vector (35)."""
