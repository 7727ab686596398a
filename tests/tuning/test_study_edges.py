"""Study decisions at their edges: the pruner's start-up, a run joining with the same seed,
what the summary reports per trial, which trial counts as the best, whose running trials are
orphans, and which storage specs are refused."""

from __future__ import annotations

import json
import math
import os
import subprocess

import optuna
import pytest
from optuna.distributions import FloatDistribution, IntDistribution
from optuna.trial import TrialState, create_trial

from graspstate.errors import InputError
from graspstate.tuning.space import SEARCH_SPACE
from graspstate.tuning.storage import check_storage, open_storage
from graspstate.tuning.study import (
    PRUNER_STARTUP_TRIALS,
    TuneRequest,
    evaluate_trial,
    fail_orphaned_trials,
    make_pruner,
    prepare_study,
    run_workers,
    summarize,
)

from .conftest import BASE_PARAMS, FAKE_FACTORY
from .fake_objective import BowlObjective


class CountingBowl(BowlObjective):
    def __init__(self) -> None:
        self.calls: list[int] = []

    def fold_errors(self, params, fold):
        self.calls.append(fold)
        return super().fold_errors(params, fold)


def _perfect(study: optuna.Study, n: int) -> None:
    dist = {"x": FloatDistribution(0, 1)}
    for i in range(n):
        study.add_trial(create_trial(params={"x": i / 10}, distributions=dist, value=0.0,
                                     intermediate_values={0: 0.0, 1: 0.0, 2: 0.0}))


def test_no_trial_is_pruned_before_the_pruners_start_up_trials_have_finished():
    study = optuna.create_study(pruner=make_pruner())
    _perfect(study, PRUNER_STARTUP_TRIALS - 1)
    objective = CountingBowl()
    value = evaluate_trial(study.ask(), objective, BASE_PARAMS)  # worse than all, not pruned
    assert value > 0 and objective.calls == [0, 1, 2, 3]
    study2 = optuna.create_study(pruner=make_pruner())
    _perfect(study2, PRUNER_STARTUP_TRIALS)
    objective = CountingBowl()
    with pytest.raises(optuna.TrialPruned):
        evaluate_trial(study2.ask(), objective, BASE_PARAMS)
    assert objective.calls == [0]  # from then on a poor set costs one fold


def _request(tmp_path, journal, n_trials, seed=0):
    return TuneRequest(dataset=tmp_path, n_trials=n_trials, storage=str(journal), study_name="s",
                       seed=seed, workers=1, base_params=dict(BASE_PARAMS),
                       objective_factory=FAKE_FACTORY)


def test_a_run_joining_with_the_same_seed_explores_new_points(tmp_path):
    journal = tmp_path / "j.journal"
    for n in (4, 8):  # a second run of the same command with a larger budget
        request = _request(tmp_path, journal, n)
        prepare_study(request, {"objects": ["a"]})
        run_workers(request)
    store = open_storage(str(journal))
    try:
        trials = optuna.load_study(study_name="s", storage=store.storage).get_trials()
    finally:
        store.close()
    assert len(trials) == 8
    assert len({json.dumps(t.params, sort_keys=True) for t in trials}) == 8  # none replayed


def _searched(scale: float) -> tuple[dict, dict]:
    params, dists = {}, {}
    for r in SEARCH_SPACE:
        if r.integer:
            params[r.name], dists[r.name] = int(r.low), IntDistribution(int(r.low), int(r.high),
                                                                        log=r.log)
        else:
            params[r.name] = r.low * scale if r.log else r.low + scale * (r.high - r.low) / 2
            dists[r.name] = FloatDistribution(r.low, r.high, log=r.log)
    return params, dists


def _journal_study(tmp_path, trials) -> str:
    journal = str(tmp_path / "h.journal")
    store = open_storage(journal)
    try:
        study = optuna.create_study(storage=store.storage, study_name="h")
        for t in trials:
            study.add_trial(t)
    finally:
        store.close()
    return journal


def test_the_history_says_how_many_folds_each_trial_scored_and_its_last_report(tmp_path):
    p1, d = _searched(1.0)
    p2, _ = _searched(1.5)
    journal = _journal_study(tmp_path, [
        create_trial(params=p1, distributions=d, value=0.65,
                     intermediate_values={0: 0.5, 1: 0.6, 2: 0.7}),
        create_trial(params=p2, distributions=d, state=TrialState.PRUNED,
                     intermediate_values={0: 0.9, 1: 1.2}),     # pruned after its 2nd fold
    ])
    summary = summarize(journal, "h", BASE_PARAMS)
    complete, pruned = summary.history
    assert (complete["folds_scored"], complete["last_reported"]) == (4, 0.7)
    assert (pruned["folds_scored"], pruned["last_reported"]) == (2, 1.2)
    assert (summary.n_complete, summary.n_pruned, summary.best_trial) == (1, 1, 0)


def test_a_diverging_set_is_never_the_best_even_when_it_is_the_only_complete_one(tmp_path):
    p1, d = _searched(1.0)
    journal = _journal_study(tmp_path, [
        create_trial(params=p1, distributions=d, value=math.inf, intermediate_values={}),
    ])
    summary = summarize(journal, "h", BASE_PARAMS)
    assert summary.n_complete == 1
    assert (summary.best_rmse, summary.best_trial, summary.best_params) == (None, None, None)


def test_a_running_trial_of_another_machine_is_never_taken_for_orphaned(tmp_path):
    # its pid means nothing here: one that no process of this machine has must not fail it
    gone = subprocess.Popen(["true"])
    gone.wait()
    study = optuna.create_study()
    other = study.ask()
    other.set_user_attr("worker", f"another-host.example:{gone.pid}")
    here = study.ask()
    here.set_user_attr("worker", f"{os.uname().nodename}:{gone.pid}")
    assert fail_orphaned_trials(study, study._storage) == [here.number]
    states = {t.number: t.state for t in study.get_trials()}
    assert states == {other.number: TrialState.RUNNING, here.number: TrialState.FAIL}


def test_an_at_sign_in_a_postgres_urls_query_is_not_a_second_user_part():
    spec = "postgresql://tuner:pw@db.lab:5432/optuna?application_name=tune@lab"
    assert check_storage(spec) == spec


def test_a_folder_or_a_json_file_that_is_not_a_journal_is_refused_as_storage(tmp_path):
    with pytest.raises(InputError, match=r"--storage=.*storage is a folder"):
        check_storage(tmp_path)
    notes = tmp_path / "settings.json"
    notes.write_text('{"n_trials": 60}\n')  # JSON, but no journal record
    with pytest.raises(InputError, match="not an Optuna journal file"):
        check_storage(notes)
    assert notes.read_text() == '{"n_trials": 60}\n'
