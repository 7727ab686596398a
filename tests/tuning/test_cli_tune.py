"""``graspstate tune`` end to end: two worker processes on a journal file, real objective."""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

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


# ---------------------------------------------------------------- defects of a user review


@pytest.mark.parametrize("spec,secret", [
    ("sqlite:///x.db", None),
    ("mysql://tuner:s3cretpw@db.lab/optuna", "s3cretpw"),
    ("redis://:s3cretpw@localhost:6379/0", "s3cretpw"),
])
def test_a_storage_url_is_never_a_file_path(tmp_path, tune_dataset, monkeypatch, capsys,
                                            spec, secret):
    """`Path(spec).resolve()` ran before the URL check and collapsed "://" to ":/": the study
    went to a journal in a folder "sqlite:" (or "mysql:") of the cwd, exit 0, and the
    password was printed in the path."""
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    out = tmp_path / "out"
    code = main(["tune", str(tune_dataset), "--trials", "2", "--storage", spec,
                 "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 2
    assert "--storage=" in captured.err and "unsupported" in captured.err
    assert spec.split("://")[0] + "://" in captured.err
    if secret is not None:
        assert secret not in captured.err + captured.out
        assert "***" in captured.err
    assert list(cwd.iterdir()) == [] and not out.exists()  # nothing created


def test_an_unreachable_postgres_url_hides_the_password_and_creates_nothing(tmp_path,
                                                                            tune_dataset,
                                                                            capsys):
    pytest.importorskip("psycopg2")
    out = tmp_path / "out"
    # port 1: connection refused at once
    for spec in ("postgresql://tuner:s3cretpw@127.0.0.1:1/optuna",
                 "postgres://tuner:s3cr@tpw@127.0.0.1:1/optuna"):  # '@' not written as %40
        code = main(["tune", str(tune_dataset), "--trials", "2", "--storage", spec,
                     "--out", str(out)])
        captured = capsys.readouterr()
        assert code == 2, captured.err
        assert "--storage='postgres" in captured.err and "tuner:***@127.0.0.1" in captured.err
        assert "s3cr" not in captured.err and "tpw" not in captured.err
        assert not out.exists()


def test_out_that_is_an_existing_file_is_an_error_before_any_work(tmp_path, tune_dataset,
                                                                  capsys):
    afile = tmp_path / "afile"
    afile.write_text("keep me\n")
    code = main(["tune", str(tune_dataset), "--trials", "2", "--out", str(afile)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith(f"error: {afile}: --out: exists and is not a folder")
    assert afile.read_text() == "keep me\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # no journal anywhere
    assert main(["tune", str(tune_dataset), "--trials", "2", "--out", str(afile / "sub")]) == 2
    assert "is not a folder" in capsys.readouterr().err


def test_too_few_annotated_trials_names_the_dataset_and_the_counts(tmp_path, capsys):
    from dataclasses import replace

    from graspstate.data.store import Dataset

    from .conftest import ramp_trial

    root = make_dataset(tmp_path / "xe1", n_objects=2, n_trials=1)
    bare = ramp_trial("bare", "trial_01", seed=99, grasp_step=2, deform_step=8)
    Dataset(root).add_trials([replace(bare, annotations=[])])
    code = main(["tune", str(root), "--trials", "5"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith(f"error: {root}: annotated trials per object=")
    assert "{'bare': 0, 'obj0': 1, 'obj1': 1}" in err
    assert "tuning needs an object with at least 2 annotated trials" in err
    assert not (root / "_cache" / "tune").exists()  # the output folder was made first


def _start_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.startswith("study 'r' on ")]
    assert len(lines) == 1, err
    return lines[0]


def test_a_rerun_says_what_trials_means_and_reports_the_whole_study(tmp_path, capsys):
    """--trials is the study's total: a rerun with a smaller N runs nothing, but the log said
    "N trials" while the summary said the study's count."""
    root = make_dataset(tmp_path / "ds", n_objects=2, n_trials=2)
    out = tmp_path / "out"
    run = ["tune", str(root), "--study", "r", "--out", str(out)]
    assert main([*run, "--trials", "3"]) == 0
    captured = capsys.readouterr()
    assert "3 trials to run, 1 worker(s)" in _start_line(captured.err)
    assert "3 trials in the study (" in captured.out and "3 new in" in captured.out

    assert main([*run, "--trials", "2"]) == 0
    captured = capsys.readouterr()
    line = _start_line(captured.err)
    assert "3 trials already, --trials 2 is the study's total: no new trial" in line
    assert "3 trials in the study (" in captured.out and "0 new in" in captured.out

    assert main([*run, "--trials", "4", "--json"]) == 0
    captured = capsys.readouterr()
    assert "3 trials already, 1 new to reach --trials 4" in _start_line(captured.err)
    payload = json.loads(captured.out)
    assert (payload["n_trials"], payload["n_new"], payload["budget"]) == (4, 1, 4)


def test_help_of_params_names_exactly_the_keys_taken_from_it(tmp_path, capsys):
    """The help left out mirror_fingers (and input_connectivity, bias_scaling), which every
    trial takes from --params as it takes encoding, seed and sparsity_meaning."""
    import re

    from graspstate.predictor.params import GSP_KEYS, save_params
    from graspstate.tuning.space import SEARCHED_KEYS

    with pytest.raises(SystemExit) as exc:
        main(["tune", "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    listed = re.search(r"unsearched keys \(([^)]*)\)", text)
    assert listed is not None, text
    unsearched = [k for k in GSP_KEYS if k not in SEARCHED_KEYS]
    assert sorted(listed.group(1).split(", ")) == sorted(unsearched)

    # ... and they really are what the trials train with, whatever the file says
    custom = {"sparsity_meaning": "connectivity", "encoding": "onehot", "seed": 3,
              "mirror_fingers": False, "input_connectivity": 0.5, "bias_scaling": 0.25}
    assert sorted(custom) == sorted(unsearched)
    params = tmp_path / "custom.json"
    save_params(params, dict(load_params(None), **custom))
    root = make_dataset(tmp_path / "ds", n_objects=2, n_trials=2)
    code = main(["tune", str(root), "--trials", "1", "--params", str(params), "--out",
                 str(tmp_path / "out"), "--json", "--quiet"])
    assert code == 0
    payload = json.loads(capsys.readouterr().out)
    assert {k: payload["best_params"][k] for k in custom} == custom


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return stat.exists() and stat.read_text().rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(),
                    reason="reads /proc")
@pytest.mark.parametrize("how", ["sigterm to the parent", "ctrl-c to the group"])
def test_a_stopped_tune_stops_its_workers_and_leaves_no_trial_running(tmp_path, tune_dataset,
                                                                      how):
    # `timeout`, SLURM and systemd stop a job with SIGTERM: it killed the parent only, and
    # both workers went on filling the study with no one to stop them. A terminal's Ctrl-C
    # (SIGINT to the whole group) printed a traceback per worker and could leave trials
    # RUNNING, interrupted inside the journal write
    import signal
    import subprocess
    import sys
    import time

    journal = tmp_path / "study.journal"
    log = (tmp_path / "stderr.txt").open("wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "graspstate.cli", "tune", str(tune_dataset), "--trials",
         "100000", "--workers", "2", "--storage", str(journal), "--study", "s",
         "--out", str(tmp_path / "out"), "--quiet"],
        stdout=subprocess.DEVNULL, stderr=log, start_new_session=True)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(workers) < 2:
            time.sleep(0.2)
            workers = [c for c in _children(proc.pid)
                       if "spawn_main" in Path(  # not resource_tracker
                           f"/proc/{c}/cmdline").read_bytes().decode(errors="replace")]
        assert len(workers) == 2, "the workers never started"
        time.sleep(2.0)  # let them run trials
        if how == "sigterm to the parent":
            proc.send_signal(signal.SIGTERM)
        else:
            os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=60) == 130, (tmp_path / "stderr.txt").read_text()
        assert "Traceback" not in (tmp_path / "stderr.txt").read_text()
        gone = time.monotonic() + 15
        while any(_alive(w) for w in workers) and time.monotonic() < gone:
            time.sleep(0.1)
        assert not any(_alive(w) for w in workers), "a worker outlived the stopped tune"
    finally:  # never leave a worker behind, whatever failed
        for pid in [proc.pid, *workers]:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        proc.wait(timeout=10)
        log.close()
    store = open_storage(str(journal))
    trials = optuna.load_study(study_name="s", storage=store.storage).get_trials()
    store.close()
    assert not [t.number for t in trials if t.state == TrialState.RUNNING]


def test_no_more_workers_than_new_trials(tmp_path, tune_dataset, capsys):
    # --workers 64 for 3 trials spawned 64 processes on a 2-core machine
    code = main(["tune", str(tune_dataset), "--trials", "2", "--workers", "6",
                 "--storage", str(tmp_path / "j.journal"), "--study", "w",
                 "--out", str(tmp_path / "out"), "--json", "--quiet"])
    captured = capsys.readouterr()
    assert code == 0
    payload = json.loads(captured.out)
    assert payload["workers"] == 2 and payload["n_trials"] == 2
