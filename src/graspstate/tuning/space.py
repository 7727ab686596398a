"""The search space of ``graspstate tune``: the six ESN and ridge hyperparameters of §IV-C.

Every range contains the paper's value (Table "Hyperparameters of the GSP"). Scales:

============== ================ ===== ========== =====================================
key            range            scale paper      why this scale
============== ================ ===== ========== =====================================
n_units        50 .. 1000 (int) log   628        cost and capacity grow multiplicatively
input_scaling  0.01 .. 10       log   0.671      the input gain acts through tanh: ratios
spectral_radius 0.05 .. 1.5     log   0.366      memory decays like rho^t: ratios matter
sparsity       0.05 .. 0.95     lin   0.816      a fraction (see ``sparsity_meaning``)
leak_rate      0.05 .. 1.0      lin   0.808      a fraction (x <- (1-a) x + a tanh(...))
ridge          1e-8 .. 10       log   0.0045     regularisation spans orders of magnitude
============== ================ ===== ========== =====================================

Every other key of a hyperparameter file (``sparsity_meaning``, ``encoding``, ``seed``,
``mirror_fingers``, ``input_connectivity``, ``bias_scaling``: ``GSP_KEYS`` of
:mod:`graspstate.predictor.params` minus ``SEARCHED_KEYS``) is copied from the base set (the
``--params`` file, the paper's by default), so every trial uses the same reservoir random
stream and training and differs only in the six searched values.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import optuna


@dataclass(frozen=True)
class ParamRange:
    """One searched hyperparameter: ``low <= value <= high``, sampled on a log or linear scale."""

    name: str
    low: float
    high: float
    log: bool
    integer: bool = False

    def suggest(self, trial: optuna.trial.BaseTrial) -> int | float:
        if self.integer:
            return trial.suggest_int(self.name, int(self.low), int(self.high), log=self.log)
        return trial.suggest_float(self.name, self.low, self.high, log=self.log)

    def contains(self, value: float) -> bool:
        return self.low <= value <= self.high

    def to_json(self) -> dict[str, Any]:
        return {"low": self.low, "high": self.high, "log": self.log, "integer": self.integer}


SEARCH_SPACE: tuple[ParamRange, ...] = (
    ParamRange("n_units", 50, 1000, log=True, integer=True),
    ParamRange("input_scaling", 0.01, 10.0, log=True),
    ParamRange("spectral_radius", 0.05, 1.5, log=True),
    ParamRange("sparsity", 0.05, 0.95, log=False),
    ParamRange("leak_rate", 0.05, 1.0, log=False),
    ParamRange("ridge", 1e-8, 10.0, log=True),
)
SEARCHED_KEYS: tuple[str, ...] = tuple(r.name for r in SEARCH_SPACE)


def suggest_params(trial: optuna.trial.BaseTrial, base: Mapping[str, Any]) -> dict[str, Any]:
    """The base set with the six searched keys replaced by the trial's suggestions."""
    params = dict(base)
    for r in SEARCH_SPACE:
        params[r.name] = r.suggest(trial)
    return params


def params_from_trial(trial_params: Mapping[str, Any], base: Mapping[str, Any]) -> dict[str, Any]:
    """A full hyperparameter set from a finished trial's ``params`` and the base set."""
    params = dict(base)
    for r in SEARCH_SPACE:
        value = trial_params[r.name]
        params[r.name] = int(value) if r.integer else float(value)
    return params


def space_to_json() -> dict[str, Any]:
    return {r.name: r.to_json() for r in SEARCH_SPACE}
