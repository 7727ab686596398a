"""The benchmark and measurement scripts fail with one line that says what to do."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "GRASPSTATE_SHARED"}
    return {**env, "OPENBLAS_NUM_THREADS": "1", **extra}


def _without_reservoirpy(script: str, *argv: str) -> subprocess.CompletedProcess[str]:
    """Run ``script`` as ``python script argv`` in an interpreter where ReservoirPy cannot be
    imported (as without the bench extra)."""
    code = ("import runpy, sys; sys.modules['reservoirpy'] = None; "
            f"sys.argv = [{script!r}, *{list(argv)!r}]; "
            f"runpy.run_path({script!r}, run_name='__main__')")
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                          text=True, timeout=120, env=_env())


@pytest.mark.parametrize("script, argv", [
    ("benchmarks/bench_predictor.py", ("--quick",)),
    # small, so that the old behaviour (a traceback after the studies) fails quickly too
    ("benchmarks/bench_tune.py", ("--trials", "2", "--sets", "1", "--repeats", "1")),
])
def test_a_benchmark_without_reservoirpy_says_to_install_the_bench_extra(script, argv):
    # bench_predictor.py ended in "ModuleNotFoundError: No module named 'reservoirpy'", and
    # bench_tune.py got there only after simulating a dataset and running its studies
    done = _without_reservoirpy(script, *argv)
    assert done.returncode != 0
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert "ReservoirPy" in lines[0] and 'pip install -e ".[bench]"' in lines[0]
    assert done.stdout == ""  # nothing ran before the check


def _measure(*argv: str, script: Path = REPO / "scripts" / "measure_xela_sample.py",
             **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(script), *argv], capture_output=True,
                          text=True, timeout=300, env=_env(**env))


def test_measure_xela_sample_without_the_sample_names_the_argument_to_pass(tmp_path):
    # in a clone placed elsewhere: "error: /tmp/.../repo/../shared/data/xela_real_sample: no
    # such folder", which did not say that the sample's folder can be given
    clone = tmp_path / "elsewhere" / "repo"
    (clone / "scripts").mkdir(parents=True)
    shutil.copy(REPO / "scripts" / "measure_xela_sample.py", clone / "scripts")
    done = _measure("--simulated", script=clone / "scripts" / "measure_xela_sample.py")
    assert done.returncode == 2 and done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    default = tmp_path / "elsewhere" / "shared" / "data" / "xela_real_sample"
    assert f"no real XELA sample at {default} " in lines[0]
    assert "SAMPLE_DIR" in lines[0] and "GRASPSTATE_SHARED" in lines[0]
    # $GRASPSTATE_SHARED, when set, is the default's base
    done = _measure(GRASPSTATE_SHARED=str(tmp_path / "nowhere"))
    assert done.returncode == 2
    assert str(tmp_path / "nowhere" / "data" / "xela_real_sample") in done.stderr
    assert "SAMPLE_DIR" in done.stderr
    # a SAMPLE_DIR given that is not there is named as such
    done = _measure(str(tmp_path / "missing"))
    assert done.returncode == 2
    assert done.stderr.strip() == f"error: SAMPLE_DIR={tmp_path / 'missing'}: no such folder"


def test_measure_xela_sample_reads_the_sample_given_as_its_argument(xela_sample_dir, tmp_path):
    done = _measure(str(xela_sample_dir), "--json",
                    GRASPSTATE_SHARED=str(tmp_path / "nowhere"))
    assert done.returncode == 0, done.stderr
    assert '"recordings": 6' in done.stdout
