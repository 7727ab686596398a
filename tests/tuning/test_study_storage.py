"""Several worker processes on one study: exact trial budget, nothing lost or duplicated."""

from __future__ import annotations

import json
import os
import subprocess

import optuna
import pytest
from optuna.trial import TrialState

from graspstate.errors import InputError
from graspstate.tuning.storage import open_storage
from graspstate.tuning.study import TuneRequest, prepare_study, run_workers, summarize

from .conftest import BASE_PARAMS, FAKE_FACTORY


def _request(tmp_path, storage, *, n_trials, workers, study="s", seed=0):
    return TuneRequest(dataset=tmp_path, n_trials=n_trials, storage=str(storage),
                       study_name=study, seed=seed, workers=workers,
                       base_params=dict(BASE_PARAMS), objective_factory=FAKE_FACTORY)


def check_study(storage: str, study_name: str, n_trials: int, n_workers: int) -> None:
    store = open_storage(storage)
    try:
        trials = optuna.load_study(study_name=study_name, storage=store.storage).get_trials()
    finally:
        store.close()
    assert len(trials) == n_trials
    assert sorted(t.number for t in trials) == list(range(n_trials))
    assert len({t._trial_id for t in trials}) == n_trials
    assert all(t.state in (TrialState.COMPLETE, TrialState.PRUNED) for t in trials)
    # Seeded per worker: no two trials sampled the same point.
    assert len({json.dumps(t.params, sort_keys=True) for t in trials}) == n_trials
    assert len({t.user_attrs["worker"] for t in trials}) == n_workers
    # The pruner saw the folds: complete trials reported every fold but the last.
    for t in trials:
        if t.state == TrialState.COMPLETE:
            assert sorted(t.intermediate_values) == [0, 1, 2]


def test_two_workers_on_a_journal_file(tmp_path):
    journal = tmp_path / "study.journal"
    (tmp_path / "expect_workers").write_text("2")
    request = _request(tmp_path, journal, n_trials=24, workers=2)
    prepare_study(request, {"objects": ["a"]})
    codes = run_workers(request)
    assert codes == [0, 0]
    check_study(str(journal), "s", 24, 2)
    summary = summarize(str(journal), "s", BASE_PARAMS)
    assert summary.n_trials == 24 and summary.n_failed == 0 and summary.n_running == 0
    assert summary.n_complete + summary.n_pruned == 24
    assert summary.best_rmse == min(h["value"] for h in summary.history
                                    if h["state"] == "complete")
    assert summary.best_params["encoding"] == "ordinal"

    # Joining the study later with a larger budget adds exactly the missing trials.
    for f in tmp_path.glob("worker-*"):
        f.unlink()
    (tmp_path / "expect_workers").unlink()
    more = _request(tmp_path, journal, n_trials=30, workers=1, seed=1)
    prepare_study(more, {"objects": ["a"]})
    run_workers(more)
    store = open_storage(str(journal))
    trials = optuna.load_study(study_name="s", storage=store.storage).get_trials()
    store.close()
    assert sorted(t.number for t in trials) == list(range(30))
    assert len({json.dumps(t.params, sort_keys=True) for t in trials}) == 30


def test_budget_already_met_runs_nothing(tmp_path):
    journal = tmp_path / "j.journal"
    request = _request(tmp_path, journal, n_trials=3, workers=1)
    prepare_study(request, {"objects": ["a"]})
    run_workers(request)
    run_workers(request)
    assert summarize(str(journal), "s", BASE_PARAMS).n_trials == 3


def test_joining_a_study_made_on_other_data_is_refused(tmp_path):
    journal = tmp_path / "j.journal"
    prepare_study(_request(tmp_path, journal, n_trials=1, workers=1), {"objects": ["a"]})
    with pytest.raises(InputError, match=r"made on other data \(objects: the study's "
                                         r"\[\"a\"\], this run's \[\"b\"\]\)"):
        prepare_study(_request(tmp_path, journal, n_trials=1, workers=1), {"objects": ["b"]})


def test_same_seed_one_worker_repeats_itself(tmp_path):
    values = []
    for name in ("one", "two"):
        journal = tmp_path / f"{name}.journal"
        request = _request(tmp_path, journal, n_trials=14, workers=1, seed=7)
        prepare_study(request, {"objects": ["a"]})
        run_workers(request)
        values.append([h["value"] for h in summarize(str(journal), "s", BASE_PARAMS).history])
    assert values[0] == values[1]


@pytest.mark.parametrize("spec", ["sqlite:///x.db", "mysql://u@h/db", ""])
def test_unsupported_storage_is_an_input_error(spec):
    with pytest.raises(InputError, match="--storage"):
        open_storage(spec)


def test_a_file_that_is_not_a_journal_is_an_input_error(tmp_path):
    # an SQLite database from an earlier Optuna run, given as a path: Optuna's journal reader
    # failed on it with a bare UnicodeDecodeError (any other file: a JSONDecodeError)
    db = tmp_path / "study.db"
    optuna.create_study(storage=f"sqlite:///{db}", study_name="s")
    with pytest.raises(InputError, match=r"--storage=.*study\.db.*is an SQLite database"):
        prepare_study(_request(tmp_path, db, n_trials=1, workers=1), {"objects": ["a"]})
    other = tmp_path / "notes.txt"
    other.write_text("not a journal\n")
    with pytest.raises(InputError, match="not an Optuna journal file"):
        open_storage(str(other))
    # an empty file, or a journal, opens as before
    (tmp_path / "empty.journal").write_bytes(b"")
    open_storage(str(tmp_path / "empty.journal")).close()
    journal = tmp_path / "j.journal"
    prepare_study(_request(tmp_path, journal, n_trials=1, workers=1), {"objects": ["a"]})
    prepare_study(_request(tmp_path, journal, n_trials=1, workers=1), {"objects": ["a"]})


def test_trials_of_dead_workers_do_not_block_the_budget(tmp_path):
    journal = tmp_path / "j.journal"
    request = _request(tmp_path, journal, n_trials=5, workers=1)
    prepare_study(request, {"objects": ["a"]})
    gone = subprocess.Popen(["true"])
    gone.wait()  # a pid that no longer exists
    store = open_storage(str(journal))
    study = optuna.load_study(study_name="s", storage=store.storage)
    labels = {"dead": f"{os.uname().nodename}:{gone.pid}", "unlabelled": None,
              "other host": "some-other-host:1"}
    numbers = {}
    for name, label in labels.items():
        trial = study.ask()
        if label is not None:
            trial.set_user_attr("worker", label)
        numbers[name] = trial.number
    store.close()

    run_workers(request)
    store = open_storage(str(journal))
    trials = {t.number: t for t in
              optuna.load_study(study_name="s", storage=store.storage).get_trials()}
    store.close()
    assert trials[numbers["dead"]].state == TrialState.FAIL
    assert trials[numbers["unlabelled"]].state == TrialState.FAIL
    assert trials[numbers["other host"]].state == TrialState.RUNNING  # may still be alive
    finished = [t for t in trials.values() if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
    assert len(finished) == 4  # 5 counted = 4 finished + the other host's running trial


def test_a_result_for_a_trial_failed_by_another_worker_is_dropped():
    from graspstate.tuning.study import _tell

    study = optuna.create_study()
    trial = study.ask()
    study.tell(study.ask(), 1.0)
    study._storage.set_trial_state_values(trial._trial_id, state=TrialState.FAIL)
    _tell(study, trial, TrialState.COMPLETE, 0.5)  # no error: the worker goes on
    assert study.trials[0].state == TrialState.FAIL
    assert study.trials[1].value == 1.0


def test_mirror_setting_is_part_of_what_a_study_searches(tmp_path):
    """A study made before ``mirror_fingers`` existed scored unmirrored training: a run with
    ``mirror_fingers: false`` joins it, one with the new default (true) does not."""
    from dataclasses import replace

    journal = tmp_path / "j.journal"
    old = _request(tmp_path, journal, n_trials=1, workers=1)
    old = replace(old, base_params={k: v for k, v in old.base_params.items()
                                    if k != "mirror_fingers"})
    prepare_study(old, {"objects": ["a"]})
    plain = replace(old, base_params=dict(old.base_params, mirror_fingers=False))
    prepare_study(plain, {"objects": ["a"]})
    # it said "made with a different fixed": the key and both values are named now
    with pytest.raises(InputError, match=r"with other unsearched parameters \(mirror_fingers: "
                                         r"the study's none, this run's true\)"):
        prepare_study(replace(old, base_params=dict(old.base_params, mirror_fingers=True)),
                      {"objects": ["a"]})


def test_the_in_process_worker_runs_blas_on_one_thread(tmp_path):
    # the objective's matrices are small; more BLAS threads only spin (on a busy 2-core
    # machine 60 trials took 20 s instead of 1 s)
    from threadpoolctl import threadpool_info

    from .conftest import fake_objective

    request = TuneRequest(dataset=tmp_path, n_trials=4, storage=str(tmp_path / "j.journal"),
                          study_name="s", seed=0, workers=1, base_params=dict(BASE_PARAMS),
                          objective_factory=f"{fake_objective.__name__}:build_thread_recording")
    prepare_study(request, {"objects": ["a"]})
    before = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
    assert run_workers(request) == [0]
    seen = (tmp_path / "blas_threads").read_text().split()
    assert seen and set(seen) == {"1"}
    # and the limit is lifted afterwards
    assert [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"] == before


def test_two_runs_starting_one_study_on_other_data_at_once_cannot_both_join(tmp_path,
                                                                           monkeypatch):
    """prepare_study read the study's record and wrote its own outside the claim lock: two
    runs that started a new study at the same moment on different data both saw no record,
    both wrote theirs, and both went on tuning one study on two datasets."""
    import threading
    import time

    real_set = optuna.Study.set_user_attr

    def slow_set(self, key, value):  # widen the window between reading and recording
        time.sleep(0.1)
        real_set(self, key, value)

    monkeypatch.setattr(optuna.Study, "set_user_attr", slow_set)
    journal = tmp_path / "j.journal"
    errors: list[Exception] = []

    def start(objects):
        try:
            prepare_study(_request(tmp_path, journal, n_trials=1, workers=1),
                          {"objects": objects})
        except InputError as exc:
            errors.append(exc)

    threads = [threading.Thread(target=start, args=([name],)) for name in ("a", "b")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(errors) == 1 and "made on other data" in str(errors[0])


@pytest.mark.parametrize("spec", ["mysql://tuner:s3cretpw@h/db", "sqlite://tuner:s3cretpw@h/x",
                                  "postgresql://tuner:s3cr@tpw@h/db"])
def test_a_refused_storage_url_hides_its_password(tmp_path, spec, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match="--storage") as exc:
        open_storage(spec)
    assert "s3cr" not in str(exc.value) and "tpw" not in str(exc.value)
    assert "tuner:***@h" in str(exc.value)
    assert list(tmp_path.iterdir()) == []


def test_describe_hides_every_kind_of_url_password():
    from graspstate.tuning.storage import describe

    assert describe("mysql://u:pw@h/db") == "mysql://u:***@h/db"
    assert describe("postgresql://u:p@w@h:5432/db") == "postgresql://u:***@h:5432/db"
    assert describe("postgresql:///db?host=/tmp&password=pw") == (
        "postgresql:///db?host=/tmp&password=***")
    assert describe("postgresql://h:5432/db") == "postgresql://h:5432/db"
    assert describe("/a/b:c/study.journal") == "/a/b:c/study.journal"


def test_joining_a_study_fails_its_dead_workers_trials_before_the_plan_is_told(tmp_path):
    # "242 trials already, 2 running, 6 new": the 2 were orphans, failed only once a worker
    # claimed its first trial, so the run then ran 8
    from graspstate.tuning.study import summarize

    journal = tmp_path / "j.journal"
    request = _request(tmp_path, journal, n_trials=5, workers=1)
    prepare_study(request, {"objects": ["a"]})
    gone = subprocess.Popen(["true"])
    gone.wait()
    store = open_storage(str(journal))
    study = optuna.load_study(study_name="s", storage=store.storage)
    study.ask().set_user_attr("worker", f"{os.uname().nodename}:{gone.pid}")
    store.close()
    assert summarize(str(journal), "s", BASE_PARAMS).n_running == 1
    prepare_study(request, {"objects": ["a"]})  # the next run joins
    after = summarize(str(journal), "s", BASE_PARAMS)
    assert (after.n_running, after.n_failed) == (0, 1)
