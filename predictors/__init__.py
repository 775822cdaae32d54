"""predictors: the reaction-predictor interface, registry and the HMM / MDN / IRL predictors.

Light to import: the models (hmmlearn, torch) load only when a predictor is made (``train``: a
:class:`merge_env.samples.SampleBatch`; the docs build runs this example):

>>> from predictors import make
>>> from predictors.conformance import make_synthetic_samples
>>> train = make_synthetic_samples(n_cases=8, samples_per_case=4, seed=0)
>>> model = make("irl", random_state=0).fit(train)
>>> model.predict_proba(train.queries).shape    # (N, M), rows sum to 1
(32, 4)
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
