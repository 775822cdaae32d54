"""merge_env: the ramp-merge road, vehicles, simulator, environments, data and prototypes.

Nothing here imports :mod:`predictors` or :mod:`eval` at module level; the what-if API takes a
predictor object.
"""

from merge_env.config import DEFAULT_TIME, Mode, Outcome, Role, TimeConfig
from merge_env.road import OFF_ROAD, RoadGeometry
from merge_env.samples import DEFAULT_PATTERNS, QueryBatch, SampleBatch, split_by_case
from merge_env.tracks import Case, Track

__version__ = "0.1.0"

__all__ = [
    "DEFAULT_PATTERNS",
    "DEFAULT_TIME",
    "OFF_ROAD",
    "Case",
    "Mode",
    "Outcome",
    "QueryBatch",
    "RoadGeometry",
    "Role",
    "SampleBatch",
    "TimeConfig",
    "Track",
    "__version__",
    "split_by_case",
]
