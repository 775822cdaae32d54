"""predictors: the reaction-predictor interface, registry and the HMM / MDN / IRL predictors.

Light to import: the models (hmmlearn, torch) load only when a predictor is made::

    from predictors import make, available
    model = make("irl").fit(train)          # train: merge_env.samples.SampleBatch
    probs = model.predict_proba(queries)    # (N, M), rows sum to 1
"""

from predictors.base import (
    FORMAT_VERSION,
    ModelFileError,
    NotFittedError,
    PatternMismatchError,
    ReactionPredictor,
)
from predictors.registry import ENTRY_POINT_GROUP, available, load_model, make, register, unregister

__all__ = [
    "ENTRY_POINT_GROUP",
    "FORMAT_VERSION",
    "ModelFileError",
    "NotFittedError",
    "PatternMismatchError",
    "ReactionPredictor",
    "available",
    "load_model",
    "make",
    "register",
    "unregister",
]
