import json

import numpy as np
import pytest

from graspstate.cli import main
from graspstate.data.store import Dataset
from graspstate.data.xela import XELA_COLUMNS, read_xela_sensor_csv, xela_trial
from graspstate.errors import InputError
from graspstate.features import FeatureScaler, raw_step_features


def test_real_xela_recordings_import_and_give_finite_features(tmp_path, xela_sample_dir,
                                                              capsys):
    episodes = sorted(p for p in xela_sample_dir.iterdir() if p.is_dir())
    assert len(episodes) == 3
    ds_path = tmp_path / "ds"
    code = main(["import", "xela", *map(str, episodes), "--object", "box", "--dataset",
                 str(ds_path), "--commanded-ramp", "--json", "-q"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert len(report["imported"]) == 3
    trials = list(Dataset(ds_path).trials("box"))
    raw = [raw_step_features(t) for t in trials]
    scaler = FeatureScaler().fit(raw)
    for t, r in zip(trials, raw, strict=True):
        counts = read_xela_sensor_csv(xela_sample_dir / t.trial_id / "xela_sensor1.csv")
        np.testing.assert_array_equal(t.tactile[:, 0], counts)
        assert 30000 < np.median(counts[:, :, 2]) < 45000  # raw z counts near 37,400
        u = scaler.transform(r)
        assert np.all(np.isfinite(u)) and u.min() >= 0.0 and u.max() <= 1.0
        assert "commanded ramp" in t.notes
        # Time comes from meta_data.csv's frequency_hz: even rows.
        assert np.allclose(np.diff(t.time_s), np.diff(t.time_s)[0])
    # Contact raises mean z by hundreds to thousands of counts (SOURCE.md).
    assert max(r[:, :2].max() for r in raw) > 500


def _write_log(path, n=40, time_col=None, seed=0):
    rng = np.random.default_rng(seed)
    data = 37400 + rng.normal(0, 2, (n, 48))
    header = list(XELA_COLUMNS)
    if time_col:
        header = [time_col, *header]
        data = np.column_stack([100.0 + np.arange(n) * 0.025, data])
    np.savetxt(path, data, delimiter=",", header=",".join(header), comments="")
    return path


def test_time_column_and_force_log(tmp_path):
    left = _write_log(tmp_path / "l.csv", time_col="timestamp")
    right = _write_log(tmp_path / "r.csv", time_col="timestamp", seed=1)
    force = tmp_path / "force.csv"
    t = np.arange(40) * 0.025
    steps = np.minimum(np.arange(40) // 10, 3)
    np.savetxt(force, np.column_stack([t, 0.1 * (steps + 1), steps]), delimiter=",",
               header="time_s,force_N,step", comments="")
    trial = xela_trial(left, right, object="cup", trial_id="t1", force_log=force,
                       force_steps_N=(0.1, 0.2, 0.3, 0.4))
    assert trial.time_s[0] == 0.0 and trial.n_steps == 4
    np.testing.assert_allclose(trial.force_N[trial.step == 2], 0.3)


def test_xela_errors_name_the_problem(tmp_path):
    left = _write_log(tmp_path / "l.csv")
    short = _write_log(tmp_path / "r.csv", n=30)
    with pytest.raises(InputError, match="left has 40 rows, right has 30"):
        xela_trial(left, short, object="o", trial_id="t", rate_hz=40, commanded_ramp=True)
    with pytest.raises(InputError, match="no time column"):
        xela_trial(left, left, object="o", trial_id="t", commanded_ramp=True)
    with pytest.raises(InputError, match="carry no force"):
        xela_trial(left, left, object="o", trial_id="t", rate_hz=40)
    bad = tmp_path / "bad.csv"
    bad.write_text("txl1_x,txl1_y\n1,2\n")
    with pytest.raises(InputError, match="expected 48 taxel columns") as exc:
        read_xela_sensor_csv(bad)
    assert "bad.csv" in str(exc.value)
