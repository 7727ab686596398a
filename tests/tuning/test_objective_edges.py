"""The tuning objective at its edges: one objective scoring many sets (its reservoir cache) and
a set that leaves out the optional ``mirror_fingers``."""

from __future__ import annotations

import pytest

from graspstate.data.store import Dataset
from graspstate.predictor.params import OPTIONAL_PARAMS, load_params
from graspstate.tuning.objective import PredictabilityObjective, labelled_sequences
from graspstate.tuning.study import full_rmse

SMALL = {**load_params(None), "n_units": 120, "input_scaling": 0.9, "spectral_radius": 0.8,
         "leak_rate": 0.5, "ridge": 1e-3}


@pytest.mark.parametrize("change", [
    {"leak_rate": 0.3}, {"seed": 4}, {"sparsity_meaning": "connectivity"},
    {"spectral_radius": 0.5}, {"input_scaling": 0.4}, {"sparsity": 0.5}, {"n_units": 90},
])
def test_a_shared_objective_scores_a_set_as_a_fresh_one_does(tune_dataset, change):
    # a study scores every trial with one objective, which keeps the last reservoir: a set
    # that differs in any reservoir setting must not be scored on the previous set's reservoir
    seqs = labelled_sequences(list(Dataset(tune_dataset).trials()))
    shared = PredictabilityObjective(seqs)
    before = full_rmse(shared, SMALL)
    params = {**SMALL, **change}
    assert full_rmse(shared, params) == full_rmse(PredictabilityObjective(seqs), params)
    assert full_rmse(shared, params) != before


def test_a_set_without_mirror_fingers_trains_as_the_predictor_does_by_default(tune_dataset):
    seqs = labelled_sequences(list(Dataset(tune_dataset).trials()))
    objective = PredictabilityObjective(seqs)
    default = OPTIONAL_PARAMS["mirror_fingers"]
    bare = {k: v for k, v in SMALL.items() if k != "mirror_fingers"}
    assert full_rmse(objective, bare) == full_rmse(objective, {**bare, "mirror_fingers": default})
    assert full_rmse(objective, bare) != full_rmse(objective,
                                                   {**bare, "mirror_fingers": not default})
