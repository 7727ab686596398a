"""Hyperparameter search for the Grasp State Predictor with Optuna (paper §IV-C).

- :mod:`graspstate.tuning.space`: the searched ranges (``SEARCH_SPACE``);
- :mod:`graspstate.tuning.storage`: journal file or PostgreSQL storage, and the claim lock;
- :mod:`graspstate.tuning.study`: the seeded TPE study, pruning between folds, W workers;
- :mod:`graspstate.tuning.objective`: the predictability-protocol RMSE, batched;
- :mod:`graspstate.tuning.plot`: the optimisation-history PNG.
"""

from graspstate.tuning.space import SEARCH_SPACE, SEARCHED_KEYS, ParamRange, suggest_params
from graspstate.tuning.storage import is_postgres_url, open_storage
from graspstate.tuning.study import (
    FoldedObjective,
    StudySummary,
    TuneRequest,
    full_rmse,
    prepare_study,
    run_workers,
    summarize,
)

__all__ = [
    "SEARCHED_KEYS",
    "SEARCH_SPACE",
    "FoldedObjective",
    "ParamRange",
    "StudySummary",
    "TuneRequest",
    "full_rmse",
    "is_postgres_url",
    "open_storage",
    "prepare_study",
    "run_workers",
    "suggest_params",
    "summarize",
]
