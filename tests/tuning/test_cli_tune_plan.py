"""``graspstate tune`` on a study that already has running trials: the plan it prints and the
workers it starts count them (``--trials`` is the study's total)."""

from __future__ import annotations

import dataclasses
import json
import os

import optuna

from graspstate.cli import main
from graspstate.cli.commands_tune import _plan
from graspstate.tuning.storage import open_storage


def test_the_plan_counts_running_trials_towards_the_budget():
    assert _plan(242, 2, 250, 3) == ("242 trials already, 2 running, 6 new to reach --trials "
                                     "250, 3 worker(s)")
    assert _plan(248, 2, 250, 1).startswith("248 trials already, 2 running, --trials 250 is "
                                            "the study's total: no new trial")
    assert _plan(0, 0, 5, 2) == "5 trials to run, 2 worker(s)"


def test_workers_are_capped_by_the_trials_still_to_run_counting_running_ones(tmp_path,
                                                                             tune_dataset,
                                                                             capsys):
    journal = tmp_path / "j.journal"
    run = ["tune", str(tune_dataset), "--storage", str(journal), "--study", "p",
           "--out", str(tmp_path / "out")]
    assert main([*run, "--trials", "1", "--quiet"]) == 0
    capsys.readouterr()
    store = open_storage(str(journal))  # a worker on another machine is running a trial
    try:
        study = optuna.load_study(study_name="p", storage=store.storage)
        study.ask().set_user_attr("worker", "another-host:1")
    finally:
        store.close()
    assert os.uname().nodename != "another-host"
    assert main([*run, "--trials", "3", "--workers", "4", "--json"]) == 0
    captured = capsys.readouterr()
    assert "1 trials already, 1 running, 1 new to reach --trials 3, 1 worker(s)" in captured.err
    payload = json.loads(captured.out)
    assert payload["workers"] == 1 and payload["n_trials"] == 2 and payload["n_new"] == 1


def test_a_worker_that_failed_makes_the_run_fail_even_if_another_succeeded(
        tmp_path, tune_dataset, capsys, monkeypatch):
    # one of two workers stopped with an error (its trial recorded as FAIL): the study is
    # short of its budget, so the run must not report success
    import graspstate.tuning.study as study

    real = study.run_workers

    def one_worker_failed(request, **kwargs):
        codes = real(dataclasses.replace(request, workers=1), **kwargs)
        return [*codes, 1]

    monkeypatch.setattr(study, "run_workers", one_worker_failed)
    code = main(["tune", str(tune_dataset), "--trials", "2", "--workers", "2", "--storage",
                 str(tmp_path / "j.journal"), "--study", "f", "--out", str(tmp_path / "out")])
    assert code == 1
    assert "worker exit codes [0, 1]" in capsys.readouterr().err
    assert not (tmp_path / "out" / "summary.json").exists()


def test_zero_workers_is_refused_before_any_work(tmp_path, tune_dataset, capsys):
    code = main(["tune", str(tune_dataset), "--trials", "1", "--workers", "0",
                 "--out", str(tmp_path / "out")])
    assert code == 2
    assert "--workers=0: must be at least 1" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
