"""``graspstate tune`` end to end: two worker processes on a journal file, real objective."""

from __future__ import annotations

import json

import optuna
import pytest
from optuna.trial import TrialState

from graspstate.cli import main
from graspstate.predictor.params import load_params
from graspstate.tuning.objective import build_objective
from graspstate.tuning.storage import open_storage
from graspstate.tuning.study import full_rmse

from .conftest import make_dataset


def test_tune_two_workers_journal(tmp_path, tune_dataset, capsys):
    out = tmp_path / "out"
    journal = tmp_path / "study.journal"
    code = main(["tune", str(tune_dataset), "--trials", "14", "--workers", "2",
                 "--storage", str(journal), "--study", "t1", "--seed", "3", "--out", str(out),
                 "--json", "--quiet"])
    assert code == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["n_trials"] == 14 and payload["n_failed"] == 0
    assert payload["n_complete"] + payload["n_pruned"] == 14

    store = open_storage(str(journal))
    trials = optuna.load_study(study_name="t1", storage=store.storage).get_trials()
    store.close()
    assert sorted(t.number for t in trials) == list(range(14))  # none lost, none twice
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    assert payload["best_rmse"] == min(t.value for t in complete)

    paper = load_params(None)
    assert payload["paper_params"] == paper
    assert payload["paper_rmse"] == full_rmse(build_objective(tune_dataset), paper)
    best = load_params(out / "params.json")  # the file evaluate/control take with --params
    assert best == payload["best_params"]
    # Re-scored here (other BLAS threading than the worker): equal up to rounding.
    assert full_rmse(build_objective(tune_dataset), best) == pytest.approx(payload["best_rmse"],
                                                                           rel=1e-9)
    assert (out / "history.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "summary.json").read_text())["n_trials"] == 14


def test_tune_bad_input_exits_2(tmp_path, capsys):
    root = make_dataset(tmp_path / "ds", n_objects=1, n_trials=1)
    assert main(["tune", str(root), "--trials", "2", "--quiet"]) == 2
    assert "at least 2 annotated trials" in capsys.readouterr().err
    assert main(["tune", str(root), "--trials", "0"]) == 2
    assert main(["tune", str(root), "--storage", "sqlite:///x.db"]) == 2


def test_the_paper_set_is_scored_with_the_unsearched_keys_of_params(tmp_path, capsys):
    """With --params, every trial trains as that file says (here: unmirrored, as the paper);
    the paper's set was scored with the paper file's own keys (mirrored), so
    best_no_worse_than_paper compared two different training protocols."""
    from graspstate.predictor.params import save_params
    from graspstate.tuning.space import SEARCHED_KEYS

    root = make_dataset(tmp_path / "ds", n_objects=2, n_trials=3)
    plain = tmp_path / "plain.json"
    save_params(plain, dict(load_params(None), mirror_fingers=False))
    code = main(["tune", str(root), "--trials", "2", "--params", str(plain), "--out",
                 str(tmp_path / "out"), "--json", "--quiet"])
    assert code == 0
    payload = json.loads(capsys.readouterr().out)
    paper = load_params(None)
    expected = dict(load_params(plain), **{k: paper[k] for k in SEARCHED_KEYS})
    assert payload["paper_params"] == expected
    assert payload["paper_rmse"] == full_rmse(build_objective(root), expected)
