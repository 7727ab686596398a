import json

import numpy as np
import pytest

from graspstate.cli import main
from graspstate.data.store import Dataset
from graspstate.data.xela import (
    XELA_COLUMNS,
    read_episode_rate,
    read_xela_log,
    read_xela_sensor_csv,
    xela_trial,
)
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


T0 = 1_700_000_000.0  # a logger's wall-clock (Unix) time


def _write_log(path, n=40, time_col=None, seed=0, t0=T0):
    rng = np.random.default_rng(seed)
    data = 37400 + rng.normal(0, 2, (n, 48))
    header = list(XELA_COLUMNS)
    if time_col:
        header = [time_col, *header]
        data = np.column_stack([t0 + np.arange(n) * 0.025, data])
    np.savetxt(path, data, delimiter=",", header=",".join(header), comments="", fmt="%.6f")
    return path


def _write_force(path, t, force, step=None):
    cols, header = [t, force], "time_s,force_N"
    if step is not None:
        cols, header = [*cols, step], header + ",step"
    np.savetxt(path, np.column_stack(cols), delimiter=",", header=header, comments="",
               fmt="%.6f")
    return path


def test_time_column_and_force_log(tmp_path):
    # Both loggers stamp rows with the same absolute clock; the force log starts 1 s early.
    left = _write_log(tmp_path / "l.csv", time_col="timestamp")
    right = _write_log(tmp_path / "r.csv", time_col="timestamp", seed=1)
    t = T0 - 1.0 + np.arange(80) * 0.025
    steps = np.clip((np.arange(80) - 40) // 10, 0, 3)
    force = _write_force(tmp_path / "force.csv", t, 0.1 * (steps + 1), steps)
    trial = xela_trial(left, right, object="cup", trial_id="t1", force_log=force,
                       force_steps_N=(0.1, 0.2, 0.3, 0.4))
    assert trial.time_s[0] == 0.0 and trial.n_steps == 4
    np.testing.assert_array_equal(trial.step, np.arange(40) // 10)
    np.testing.assert_allclose(trial.force_N[trial.step == 2], 0.3)


def test_force_log_on_another_clock_is_refused(tmp_path):
    left = _write_log(tmp_path / "l.csv", time_col="timestamp")
    right = _write_log(tmp_path / "r.csv", time_col="timestamp", seed=1)
    t = np.arange(40) * 0.025  # relative seconds, not the loggers' clock
    force = _write_force(tmp_path / "force.csv", t, np.full(40, 0.1))
    with pytest.raises(InputError, match=r"force log spans .* tactile samples span 0\.\.0\.975"
                       ) as exc:
        xela_trial(left, right, object="cup", trial_id="t1", force_log=force,
                   force_steps_N=(0.1, 0.2))
    assert exc.value.file == str(force) and exc.value.field == "time_s"
    # A force log that ends before the tactile logs do is refused too.
    short = _write_force(tmp_path / "short.csv", T0 + t[:30], np.full(30, 0.1))
    with pytest.raises(InputError, match="must cover the whole recording") as exc:
        xela_trial(left, right, object="cup", trial_id="t1", force_log=short,
                   force_steps_N=(0.1, 0.2))
    assert exc.value.file == str(short) and exc.value.field == "time_s"


def _ramp_force_log(path, gain=1.0, spike_at=None, untouched_rows=0):
    """100 Hz force log of 4 commanded steps of 2.5 s, measured force = gain x command; the
    first ``untouched_rows`` read ~0 N (the fingers still closing) and so do the rows after
    the ramp (released)."""
    t = np.arange(0, 10.5, 0.01)
    cmd = np.asarray([0.1, 0.2, 0.3, 0.4])[np.minimum((t // 2.5).astype(int), 3)]
    measured = gain * cmd + np.random.default_rng(3).normal(0, 0.002, t.size)
    measured[:untouched_rows] = np.abs(measured[:untouched_rows] - gain * 0.1)
    measured[t >= 10.0] = 0.003
    if spike_at is not None:
        measured[spike_at] += 0.15
    return _write_force(path, t, measured)


@pytest.mark.parametrize(("gain", "untouched_rows"),
                         [(0.98, 0), (1.02, 0), (1.1, 0), (0.9, 0), (1.0, 60)])
def test_force_log_without_steps_steps_up_at_the_midpoints(tmp_path, gain, untouched_rows):
    # Settling 2 % (or 10 %) low or high, and 0 N before contact, keep the commanded step.
    left = _write_log(tmp_path / "l.csv", n=400)
    right = _write_log(tmp_path / "r.csv", n=400, seed=1)
    force = _ramp_force_log(tmp_path / "force.csv", gain, untouched_rows=untouched_rows)
    trial = xela_trial(left, right, object="cup", trial_id="t", rate_hz=40,
                       force_log=force, force_steps_N=(0.1, 0.2, 0.3, 0.4))
    assert trial.n_steps == 4
    np.testing.assert_array_equal(trial.step, np.arange(400) // 100)


def _gripper_force_log(path, steps, *, release_s=None, noise_N=0.0, overshoot=1.0):
    """100 Hz force log of a first-order gripper (80 ms time constant) following 0 N until
    0.5 s, then ``steps`` for 2.5 s each; released to 0 N at ``release_s``, the last step
    ``overshoot`` x high, plus Gaussian noise."""
    t = np.arange(0, 12.5, 0.01)
    cmd = np.asarray(steps)[np.clip(((t - 0.5) // 2.5).astype(int), 0, len(steps) - 1)]
    cmd[t < 0.5] = 0.0
    if release_s is not None:
        cmd[t >= release_s] = 0.0
    measured = np.zeros_like(t)
    for i in range(1, t.size):
        measured[i] = measured[i - 1] + (cmd[i] - measured[i - 1]) * (0.01 / 0.08)
    measured[t > 0.5 + 2.5 * (len(steps) - 1)] *= overshoot
    measured += np.random.default_rng(1).normal(0, noise_N, t.size)
    return _write_force(path, t, measured)


@pytest.mark.parametrize(("steps", "kwargs"), [
    ((0.1, 0.2, 0.3, 0.4), {"release_s": 10.5}),  # released inside the recording
    ((0.1, 0.2, 0.3, 0.4), {"noise_N": 0.015, "overshoot": 1.15}),  # 0.46 N on step 3
    ((0.1, 0.2, 0.4, 0.8), {}),  # an uneven ladder
], ids=["release", "noise-overshoot", "uneven-ladder"])
def test_force_log_without_steps_follows_a_real_gripper(tmp_path, steps, kwargs):
    left = _write_log(tmp_path / "l.csv", n=480)
    right = _write_log(tmp_path / "r.csv", n=480, seed=1)
    force = _gripper_force_log(tmp_path / "force.csv", steps, **kwargs)
    trial = xela_trial(left, right, object="cup", trial_id="t", rate_hz=40,
                       force_log=force, force_steps_N=steps)
    assert trial.n_steps == 4 and trial.step[-1] == 3  # a release does not step down
    assert np.all(np.diff(trial.step) >= 0)
    # Commands change at 3.0, 5.5 and 8.0 s (samples 120, 220, 320); the force crosses the
    # midpoint about 55 ms (2 samples) later.
    starts = np.flatnonzero(np.diff(trial.step)) + 1
    np.testing.assert_allclose(starts, [122, 222, 322], atol=1)


def test_force_log_rows_off_the_steps_name_the_row_and_value(tmp_path):
    left = _write_log(tmp_path / "l.csv", n=400)
    right = _write_log(tmp_path / "r.csv", n=400, seed=1)
    steps = (0.1, 0.2, 0.3, 0.4)
    # A spike 0.196 -> ~0.35 N passes two midpoints between tactile samples 99 and 100.
    spike = _ramp_force_log(tmp_path / "spike.csv", 0.98, spike_at=250)
    with pytest.raises(InputError, match=r"step 1 is shorter than one tactile sample"
                       r".*row 252\)") as exc:
        xela_trial(left, right, object="cup", trial_id="t", rate_hz=40, force_log=spike,
                   force_steps_N=steps)
    assert exc.value.file == str(spike) and exc.value.field == "force_N"
    assert exc.value.value == pytest.approx(0.196 + 0.15, abs=0.01)
    # Already squeezing 0.2 N when the recording starts: not step 0.
    early = _ramp_force_log(tmp_path / "early.csv", 2.0)
    with pytest.raises(InputError, match=r"must start in step 0.*\(row 2\)") as exc:
        xela_trial(left, right, object="cup", trial_id="t", rate_hz=40, force_log=early,
                   force_steps_N=steps)
    assert exc.value.file == str(early) and exc.value.field == "force_N"
    assert exc.value.value == pytest.approx(0.2, abs=0.01)


def _episode(folder, n=40, seed=0):
    folder.mkdir()
    _write_log(folder / "xela_sensor1.csv", n=n, seed=seed)
    _write_log(folder / "xela_sensor2.csv", n=n, seed=seed + 1)
    (folder / "meta_data.csv").write_text("frequency_hz\n40\n")
    return folder


def test_one_force_log_for_several_episodes_is_refused(tmp_path, capsys):
    eps = [_episode(tmp_path / f"ep{i}", seed=2 * i) for i in (1, 2)]
    force = _write_force(tmp_path / "force.csv", np.arange(40) * 0.025,
                         np.repeat([0.1, 0.2], 20))
    ds = tmp_path / "ds"
    code = main(["import", "xela", *map(str, eps), "--object", "cup", "--dataset", str(ds),
                 "--force-log", str(force), "--force-steps", "0.1,0.2", "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0
    assert "--force-log=" in err and "force.csv" in err and "2 episodes" in err
    assert not ds.exists()
    # One episode with its own force log is fine.
    assert main(["import", "xela", str(eps[0]), "--object", "cup", "--dataset", str(ds),
                 "--force-log", str(force), "--force-steps", "0.1,0.2", "-q"]) == 0


def test_non_utf8_logs_name_the_file_and_byte_offset(tmp_path):
    left = _write_log(tmp_path / "l.csv")
    data = left.read_bytes()
    at = data.index(b"\n") + 5
    left.write_bytes(data[:at] + b"\xff" + data[at + 1:])
    with pytest.raises(InputError, match=f"byte_offset={at}: not UTF-8") as exc:
        read_xela_sensor_csv(left)
    assert exc.value.file == str(left)
    left.write_bytes(b"\xef\xbb\xbftx\xffl" + data[3:])  # in the header, after a BOM
    with pytest.raises(InputError, match="byte_offset=5: not UTF-8") as exc:
        read_xela_sensor_csv(left)
    assert exc.value.file == str(left)
    meta = tmp_path / "meta_data.csv"
    meta.write_bytes(b"frequency_hz,operator\n40,J\xf6rg\n")  # Latin-1 o-umlaut at 26
    with pytest.raises(InputError, match="byte_offset=26: not UTF-8") as exc:
        read_episode_rate(meta)
    assert exc.value.file == str(meta)


def test_byte_order_mark_before_the_time_column_is_ignored(tmp_path):
    left = _write_log(tmp_path / "l.csv", time_col="timestamp")
    left.write_bytes(b"\xef\xbb\xbf" + left.read_bytes())
    meta = tmp_path / "meta_data.csv"
    meta.write_bytes(b"\xef\xbb\xbffrequency_hz\n40\n")
    log = read_xela_log(left)
    assert log.time_s is not None and log.time_s[-1] == pytest.approx(0.975)
    assert read_episode_rate(meta) == 40.0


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
    with pytest.raises(InputError, match=r"not a XELA sensor log: 2 taxel columns; expected "
                       r"the 48 taxel columns txl1_x, txl1_y, \.\.\., txl16_z") as exc:
        read_xela_sensor_csv(bad)
    assert (exc.value.file, exc.value.field) == (str(bad), "columns")
    assert exc.value.value == ["txl1_x", "txl1_y"]


@pytest.mark.parametrize(("text", "message"), [
    ("object_name,frequency_hz\n7\n", "row 2 has 1 values, header has 2"),  # cut short
    ("frequency_hz\n\n", "file has a header but no data rows"),
    ("frequency_hz\nfast\n", "not a number"),
])
def test_bad_meta_data_csv_is_named(tmp_path, capsys, text, message):
    ep = _episode(tmp_path / "ep")
    (ep / "meta_data.csv").write_text(text)
    with pytest.raises(InputError, match=message) as exc:
        read_episode_rate(ep / "meta_data.csv")
    assert exc.value.file == str(ep / "meta_data.csv") and exc.value.field == "frequency_hz"
    code = main(["import", "xela", str(ep), "--object", "cup", "--dataset",
                 str(tmp_path / "ds"), "--commanded-ramp", "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "meta_data.csv" in err


def test_meta_data_csv_with_spaces_after_commas(tmp_path):
    meta = tmp_path / "meta_data.csv"
    meta.write_text("object_name, frequency_hz, start_time\r\n7, 41.3, 0\r\n")
    assert read_episode_rate(meta) == 41.3


def _lines(data: bytes) -> list[bytes]:
    return [line for line in data.split(b"\n") if line]


REAL_LOG_VARIANTS = [
    ("CRLF", lambda d: d.replace(b"\n", b"\r\n"), None),
    ("BOM", lambda d: b"\xef\xbb\xbf" + d, None),
    ("blank last lines", lambda d: d + b"\n\n", None),
    ("spaces after commas", lambda d: d.replace(b",", b", "), None),
    ("pandas index", lambda d: b"\n".join([b"," + _lines(d)[0]] + [
        b"%d," % i + line for i, line in enumerate(_lines(d)[1:])]),
     r"column 1: unnamed column \(a pandas index"),
    ("trailing commas", lambda d: b"\n".join(line + b"," for line in _lines(d)),
     "column 49: unnamed column"),
    ("truncated last line", lambda d: d[:-30], r"row 697 has 45 values, header has 48"),
    ("blank line between rows", lambda d: d.replace(b"\n", b"\n\n", 3),
     r"row=2: blank line 2 between data rows"),
    ("empty cell", lambda d: d.replace(b"\n49194.0,", b"\n,", 1), "txl1_x='': not a number"),
]


@pytest.mark.parametrize(("name", "edit", "error"), REAL_LOG_VARIANTS,
                         ids=[v[0] for v in REAL_LOG_VARIANTS])
def test_variants_of_a_real_xela_log(tmp_path, xela_sample_dir, name, edit, error):
    real = sorted(xela_sample_dir.glob("*/xela_sensor1.csv"))[0]
    path = tmp_path / "xela_sensor1.csv"
    path.write_bytes(edit(real.read_bytes()))
    if error is None:
        np.testing.assert_array_equal(read_xela_sensor_csv(path), read_xela_sensor_csv(real))
        return
    with pytest.raises(InputError, match=error) as exc:
        read_xela_sensor_csv(path)
    assert exc.value.file == str(path)


@pytest.mark.parametrize(("scale", "unit"), [(1e3, "milliseconds"), (1e9, "nanoseconds")])
def test_a_time_column_not_in_seconds_is_refused(tmp_path, scale, unit):
    # e.g. ROS header stamps written as integer nanoseconds: 0.025 s apart reads as 2.5e7 s
    path = tmp_path / "l.csv"
    data = np.column_stack([np.arange(40) * 0.025 * scale, 37400 + np.zeros((40, 48))])
    np.savetxt(path, data, delimiter=",", header=",".join(["timestamp", *XELA_COLUMNS]),
               comments="", fmt="%.0f")
    with pytest.raises(InputError, match=r"median sample interval .* expected seconds") as exc:
        read_xela_log(path)
    assert (exc.value.file, exc.value.field) == (str(path), "timestamp")
    assert exc.value.value == pytest.approx(0.025 * scale)


def test_left_and_right_logs_must_sample_together(tmp_path):
    left = _write_log(tmp_path / "l.csv", time_col="timestamp")
    right = _write_log(tmp_path / "r.csv", time_col="timestamp", seed=1, t0=T0 + 0.5)
    with pytest.raises(InputError, match=r"row 2 is 0\.5 s away .* paired by position") as exc:
        xela_trial(left, right, object="cup", trial_id="t1", commanded_ramp=True,
                   force_steps_N=(0.1, 0.2))
    assert (exc.value.file, exc.value.field) == (str(right), "timestamp")
    # a few milliseconds of skew between two loggers is fine
    skewed = _write_log(tmp_path / "s.csv", time_col="timestamp", seed=1, t0=T0 + 0.004)
    trial = xela_trial(left, skewed, object="cup", trial_id="t1", commanded_ramp=True,
                       force_steps_N=(0.1, 0.2))
    assert trial.n_samples == 40


# ------------------------------------------------ edits of the real logs (review 2026-12)
def _real_counts(xela_sample_dir):
    real = sorted(xela_sample_dir.glob("*/xela_sensor1.csv"))[1]
    return real, read_xela_sensor_csv(real).reshape(-1, 48)


def _save_counts(path, counts):
    np.savetxt(path, counts, delimiter=",", header=",".join(XELA_COLUMNS), comments="",
               fmt="%.1f")
    return path


def _int16(counts):
    return counts.astype(np.int64).astype(np.int16).astype(np.float64)


def _wrap_txl3_z(counts):
    """txl3_z offset to sit just below 65535, so the grasp's rise wraps it to small counts."""
    out = counts.copy()
    col = XELA_COLUMNS.index("txl3_z")
    out[:, col] = (out[:, col] + 65530 - out[0, col]) % 65536
    return out


def _dropout_txl5(counts):
    """txl5 disconnected for rows 2..5 of the file (the baseline's samples): all axes 0."""
    out = counts.copy()
    out[0:4, 12:15] = 0.0
    return out


COUNT_EDITS = [
    ("int16 log", _int16, "txl1_x", r"outside the XELA range 0\.\.65535 \(row 2\): .*int16"),
    ("uint16 wrap", _wrap_txl3_z, "txl3_z", r"jumps by .* counts from row \d+ to row \d+"),
    ("taxel dropout", _dropout_txl5, "txl5_x", r"jumps by \+\d+ counts from row 5 to row 6"),
]


@pytest.mark.parametrize(("name", "edit", "field", "message"), COUNT_EDITS,
                         ids=[c[0] for c in COUNT_EDITS])
def test_wrapped_or_dropped_counts_of_a_real_log_are_refused(tmp_path, xela_sample_dir, name,
                                                             edit, field, message):
    """Raw XELA counts are uint16: a log stored as int16 (x and z negative), a count wrapping
    past 65535 or a taxel reading 0 for a few samples gave features off by thousands (a 0 in
    the baseline's samples adds 37,000 counts to that taxel for the whole trial)."""
    _, counts = _real_counts(xela_sample_dir)
    path = _save_counts(tmp_path / "xela_sensor1.csv", edit(counts))
    with pytest.raises(InputError, match=message) as exc:
        read_xela_log(path)
    assert (exc.value.file, exc.value.field) == (str(path), field)


def test_a_taxel_dead_from_the_start_imports_and_adds_nothing(tmp_path, xela_sample_dir):
    """A taxel that reads 0 in every row has no rest reading to leave: it contributes 0 to
    the mean of 16 (the others are unchanged)."""
    real, counts = _real_counts(xela_sample_dir)
    dead = counts.copy()
    dead[:, 12:15] = 0.0
    path = _save_counts(tmp_path / "xela_sensor1.csv", dead)
    kw = {"object": "box", "trial_id": "t", "rate_hz": 40.0, "commanded_ramp": True}
    broken = raw_step_features(xela_trial(path, real, **kw))
    whole = raw_step_features(xela_trial(real, real, **kw))
    trial = xela_trial(real, real, **kw)
    from graspstate.features import step_last_indices, tactile_baseline
    z = trial.tactile[step_last_indices(trial.step), 0, 4, 2]
    z = np.clip(z - tactile_baseline(trial.tactile, trial.step)[0, 4, 2], 0, None)
    np.testing.assert_allclose(broken[:, 0], whole[:, 0] - z / 16)
    np.testing.assert_array_equal(broken[:, 1:], whole[:, 1:])


def test_a_real_log_cut_inside_its_last_value_is_refused(tmp_path, xela_sample_dir):
    real, _ = _real_counts(xela_sample_dir)
    path = tmp_path / "xela_sensor1.csv"
    data = real.read_bytes()
    path.write_bytes(data[:-5])  # "...,37123.0\n" -> "...,371": one tenth of the count
    with pytest.raises(InputError, match=r"row=221: .*ends mid-row") as exc:
        read_xela_log(path)
    assert exc.value.file == str(path)


def test_a_semicolon_separated_real_log_names_the_separator(tmp_path, xela_sample_dir):
    real, _ = _real_counts(xela_sample_dir)
    path = tmp_path / "xela_sensor1.csv"
    path.write_bytes(real.read_bytes().replace(b",", b";"))
    with pytest.raises(InputError, match=r"separator=';': .*comma-separated") as exc:
        read_xela_log(path)
    assert exc.value.file == str(path)


def test_a_force_log_in_milliseconds_is_refused(tmp_path):
    """Without a tactile time column the force log counts from the first tactile row; in ms
    it 'covered' the 10 s recording, which then read its first 10 ms: one step, 0.1 N."""
    left = _write_log(tmp_path / "l.csv", n=400)
    right = _write_log(tmp_path / "r.csv", n=400, seed=1)
    t = np.arange(0, 10.5, 0.01)
    cmd = np.asarray([0.1, 0.2, 0.3, 0.4])[np.minimum((t // 2.5).astype(int), 3)]
    force = _write_force(tmp_path / "force.csv", t * 1000.0, cmd)
    with pytest.raises(InputError, match=r"median sample interval 10, expected seconds") as exc:
        xela_trial(left, right, object="cup", trial_id="t", rate_hz=40, force_log=force,
                   force_steps_N=(0.1, 0.2, 0.3, 0.4))
    assert (exc.value.file, exc.value.field) == (str(force), "time_s")


def test_a_step_level_force_log_with_long_steps_is_read(tmp_path):
    """A force log with one row per step (its step column), 2.5 s apart, was refused as 'a
    time in milliseconds?' (median interval above 1 s)."""
    left = _write_log(tmp_path / "l.csv", n=400)
    right = _write_log(tmp_path / "r.csv", n=400, seed=1)
    t = np.asarray([0.0, 2.5, 5.0, 7.5, 10.5])
    force = _write_force(tmp_path / "force.csv", t, np.asarray([0.1, 0.2, 0.3, 0.4, 0.4]),
                         step=np.asarray([0, 1, 2, 3, 3]))
    trial = xela_trial(left, right, object="cup", trial_id="t", rate_hz=40, force_log=force,
                       force_steps_N=(0.1, 0.2, 0.3, 0.4))
    assert trial.n_steps == 4
    assert np.flatnonzero(np.diff(trial.step)).tolist() == [99, 199, 299]  # at 2.5, 5, 7.5 s
    # each step's row holds through the step: interpolated, a step's settled (last) sample
    # had nearly the next step's force, so u_t's force was one step ahead
    np.testing.assert_array_equal(trial.force_N, np.asarray([0.1, 0.2, 0.3, 0.4])[trial.step])
    assert "force_N and steps from the force log force.csv." in trial.notes


def test_a_sampled_force_log_with_a_step_column_is_still_interpolated(tmp_path):
    left = _write_log(tmp_path / "l.csv", n=400)
    right = _write_log(tmp_path / "r.csv", n=400, seed=1)
    t = np.arange(0, 10.5, 0.05)  # 20 Hz, many rows per step
    step = np.minimum((t // 2.5).astype(int), 3)
    measured = 0.1 * (step + 1) + 0.01 * np.sin(t)
    force = _write_force(tmp_path / "force.csv", t, measured, step=step)
    trial = xela_trial(left, right, object="cup", trial_id="t", rate_hz=40, force_log=force,
                       force_steps_N=(0.1, 0.2, 0.3, 0.4))
    np.testing.assert_allclose(trial.force_N, np.interp(trial.time_s, t, measured), atol=1e-6)


@pytest.mark.parametrize("steps", ["0.2,0.1", "0,0.1", "nan", "0.1,inf"])
def test_bad_force_steps_name_the_option_not_a_log(tmp_path, capsys, steps):
    """--force-steps 0.2,0.1 was reported against xela_sensor1.csv, a file with no fault."""
    ep = _episode(tmp_path / "ep")
    code = main(["import", "xela", str(ep), "--object", "cup", "--dataset",
                 str(tmp_path / "ds"), "--commanded-ramp", "--force-steps", steps, "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith(f"error: --force-steps={steps!r}: ")
    assert "xela_sensor" not in err and not (tmp_path / "ds").exists()


# ------------------------------------------------------ new-user review (force, options)
def _real_episode(xela_sample_dir):
    """The 696-row episode at frequency_hz 41.34 (16.8 s)."""
    return sorted(p for p in xela_sample_dir.iterdir() if p.is_dir())[0]


def _ladder_force_log(path, gain=1.0, span_s=17.0, n_steps=14):
    """100 Hz log of the default ladder (0.1..1.4 N) over ``span_s``, measured = gain x cmd."""
    t = np.arange(0, span_s, 0.01)
    cmd = 0.1 * (np.minimum((t / (span_s / n_steps)).astype(int), n_steps - 1) + 1)
    return _write_force(path, t, gain * cmd)


def _import_real(xela_sample_dir, tmp_path, *extra):
    ep = _real_episode(xela_sample_dir)
    return main(["import", "xela", str(ep), "--object", "box", "--dataset",
                 str(tmp_path / "ds"), *map(str, extra)])


def test_a_negated_force_log_of_a_real_episode_is_refused(tmp_path, xela_sample_dir, capsys):
    """force_N negated (a load cell reading compression as negative) imported as a one-step
    trial with no word."""
    neg = _ladder_force_log(tmp_path / "force_neg.csv", gain=-1.0)
    code = _import_real(xela_sample_dir, tmp_path, "--force-log", neg, "-q")
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0, err
    assert err.startswith(f"error: {neg}: force_N=-1.4: is negative throughout"), err
    assert "negate force_N" in err
    assert not (tmp_path / "ds").exists()


@pytest.mark.parametrize("step_column", [False, True], ids=["measured", "step-column"])
def test_a_negative_force_is_refused_with_its_row_and_value(tmp_path, step_column):
    left = _write_log(tmp_path / "l.csv", n=400)
    right = _write_log(tmp_path / "r.csv", n=400, seed=1)
    steps = (0.1, 0.2, 0.3, 0.4)
    t = np.arange(0, 10.5, 0.01)
    k = np.minimum((t // 2.5).astype(int), 3)
    measured = -np.asarray(steps)[k]
    measured[:50] = 0.004  # noise above 0 N before contact: not "negative throughout"
    force = _write_force(tmp_path / "force.csv", t, measured, k if step_column else None)
    with pytest.raises(InputError, match=r"never rises above 0\.15 N .* falls to -0\.4 N.*"
                       r"row 752\).*negate force_N") as exc:
        xela_trial(left, right, object="cup", trial_id="t", rate_hz=40, force_log=force,
                   force_steps_N=steps)
    assert (exc.value.file, exc.value.field, exc.value.value) == (str(force), "force_N", -0.4)


def test_a_force_log_that_never_reaches_step_1_is_refused(tmp_path):
    """A ramp logged in kN (max 0.0014) imported as a one-step trial."""
    left = _write_log(tmp_path / "l.csv", n=400)
    right = _write_log(tmp_path / "r.csv", n=400, seed=1)
    kn = _ladder_force_log(tmp_path / "force_kN.csv", gain=1e-3, span_s=10.5)
    with pytest.raises(InputError, match=r"never reaches step 1: .* 0\.0014 N \(row \d+\), not "
                       r"above 0\.15 N, halfway from step 0 \(0\.1 N\) to step 1") as exc:
        xela_trial(left, right, object="cup", trial_id="t", rate_hz=40, force_log=kn)
    assert (exc.value.file, exc.value.field) == (str(kn), "force_N")
    assert exc.value.value == pytest.approx(0.0014)


def test_a_partial_ramp_is_imported_and_reported(tmp_path, xela_sample_dir, capsys):
    """A force log scaled by 0.3 gave a 4-step trial of a 14-step ladder without a word."""
    scaled = _ladder_force_log(tmp_path / "force_03.csv", gain=0.3)
    assert _import_real(xela_sample_dir, tmp_path, "--force-log", scaled, "--json", "-q") == 0
    captured = capsys.readouterr()
    said = "force_N reaches only 4 of the 14 force steps (step 3, 0.4 N; the ladder goes up " \
           "to 1.4 N; measured maximum 0.42 N)"
    assert said in captured.err and captured.err.startswith("warning: box/")
    report = json.loads(captured.out)["imported"][0]
    assert (report["steps"], report["ladder_steps"]) == (4, 14)
    assert len(report["warnings"]) == 1 and said in report["warnings"][0]
    trial = next(Dataset(tmp_path / "ds").trials("box"))
    assert trial.n_steps == 4 and said in trial.notes
    # the full ladder says nothing
    full = _ladder_force_log(tmp_path / "force.csv")
    ep = _real_episode(xela_sample_dir)
    assert main(["import", "xela", str(ep), "--object", "box", "--dataset",
                 str(tmp_path / "ds2"), "--force-log", str(full), "--json"]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and json.loads(captured.out)["imported"][0]["warnings"] == []


def test_a_rate_hz_against_the_episodes_frequency_hz_is_refused(tmp_path, xela_sample_dir,
                                                                capsys):
    """--rate-hz 1000 overrode frequency_hz=41.34 silently: a 16.8 s trial lasted 0.695 s."""
    ep = _real_episode(xela_sample_dir)
    code = _import_real(xela_sample_dir, tmp_path, "--rate-hz", "1000", "--commanded-ramp", "-q")
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0, err
    assert err.startswith(f"error: {ep / 'meta_data.csv'}: frequency_hz=41.3393447983: "
                          "--rate-hz=1000 is 24.2 times this episode's rate"), err
    assert not (tmp_path / "ds").exists()
    # within 5 %: --rate-hz is used, and the notes say which rate and where it came from
    assert _import_real(xela_sample_dir, tmp_path, "--rate-hz", "40", "--commanded-ramp",
                        "--json") == 0
    capsys.readouterr()
    trial = next(Dataset(tmp_path / "ds").trials("box"))
    assert trial.duration_s == pytest.approx(695 / 40)
    assert "rows evenly spaced at 40 Hz (--rate-hz; frequency_hz=41.3393 of" in trial.notes
    # without --rate-hz: frequency_hz, recorded too
    assert main(["import", "xela", str(ep), "--object", "box", "--dataset",
                 str(tmp_path / "ds2"), "--commanded-ramp", "-q"]) == 0
    trial = next(Dataset(tmp_path / "ds2").trials("box"))
    assert trial.duration_s == pytest.approx(695 / 41.3393447983)
    assert (f"rows evenly spaced at 41.3393 Hz (frequency_hz of {ep / 'meta_data.csv'})"
            in trial.notes)


def test_a_rate_against_the_logs_time_column_is_refused(tmp_path):
    left = _write_log(tmp_path / "l.csv", time_col="timestamp")  # 40 Hz
    right = _write_log(tmp_path / "r.csv", time_col="timestamp", seed=1)
    with pytest.raises(InputError, match=r"rows are 40 Hz apart .* but rate_hz gives 100 Hz"
                       ) as exc:  # was ignored: the log's times were used without a word
        xela_trial(left, right, object="cup", trial_id="t", rate_hz=100, commanded_ramp=True,
                   force_steps_N=(0.1, 0.2))
    assert (exc.value.file, exc.value.field) == (str(left), "timestamp")
    assert exc.value.value == pytest.approx(40.0, rel=1e-4)  # stamps printed to 1 us
    trial = xela_trial(left, right, object="cup", trial_id="t", rate_hz=41, commanded_ramp=True,
                       force_steps_N=(0.1, 0.2))
    assert trial.time_s[-1] == pytest.approx(0.975)  # the log's own times


def test_trial_id_names_one_episodes_trial(tmp_path, capsys):
    """--trial-id was ignored for an episode (the trial took the folder's name)."""
    eps = [_episode(tmp_path / f"ep{i}", seed=2 * i) for i in (1, 2)]
    ds = tmp_path / "ds"
    common = ["--object", "cup", "--dataset", str(ds), "--commanded-ramp", "-q"]
    assert main(["import", "xela", str(eps[0]), "--trial-id", "foo", *common]) == 0
    assert Dataset(ds).trial_ids("cup") == ["foo"]
    assert main(["import", "xela", *map(str, eps), "--trial-id", "bar", *common]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --trial-id='bar': names one trial, but 2 episodes"), err
    assert Dataset(ds).trial_ids("cup") == ["foo"]


@pytest.mark.parametrize(("given", "missing"), [
    (["--left"], "--right"), (["--right"], "--left"), (["--left", "--right"], "--trial-id"),
    (["--trial-id", "--left"], "--right")])
def test_left_right_and_trial_id_name_the_missing_option(tmp_path, capsys, given, missing):
    """--left alone said '--trial-id=None: ... go together', naming the wrong option."""
    ep = _episode(tmp_path / "ep")
    values = {"--left": ep / "xela_sensor1.csv", "--right": ep / "xela_sensor2.csv",
              "--trial-id": "t1"}
    argv = [str(a) for opt in given for a in (opt, values[opt])]
    code = main(["import", "xela", *argv, "--object", "cup", "--dataset", str(tmp_path / "ds"),
                 "--commanded-ramp", "--rate-hz", "40", "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith(f"error: {missing}: missing: "), err
    assert "None" not in err and not (tmp_path / "ds").exists()


def test_empty_force_steps_are_refused(tmp_path, capsys):
    """--force-steps "" fell back to the default ladder."""
    ep = _episode(tmp_path / "ep")
    code = main(["import", "xela", str(ep), "--object", "cup", "--dataset",
                 str(tmp_path / "ds"), "--commanded-ramp", "--force-steps", "", "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("error: --force-steps='': must be comma-separated"), err
    assert not (tmp_path / "ds").exists()


def test_one_file_for_both_fingers_is_refused(tmp_path, capsys):
    ep = _episode(tmp_path / "ep")
    log = ep / "xela_sensor1.csv"
    for right in (log, ep / ".." / "ep" / "xela_sensor1.csv"):
        code = main(["import", "xela", "--left", str(log), "--right", str(right),
                     "--trial-id", "t", "--object", "cup", "--dataset", str(tmp_path / "ds"),
                     "--commanded-ramp", "--rate-hz", "40", "-q"])
        err = capsys.readouterr().err.strip()
        assert code == 2 and err.startswith("error: --right='"), err
        assert f": is the same file as --left={str(log)!r}: give each fingertip's own" in err
        assert not (tmp_path / "ds").exists()


def test_a_meta_data_csv_given_as_a_sensor_log_is_named(tmp_path, xela_sample_dir, capsys):
    """The real meta_data.csv as --left was reported as 'columns=0'."""
    ep = _real_episode(xela_sample_dir)
    code = main(["import", "xela", "--left", str(ep / "meta_data.csv"), "--right",
                 str(ep / "xela_sensor2.csv"), "--trial-id", "t", "--object", "box",
                 "--dataset", str(tmp_path / "ds"), "--commanded-ramp", "--rate-hz", "41", "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0, err
    assert err.startswith(f"error: {ep / 'meta_data.csv'}: columns=['object_name', "), err
    assert "not a XELA sensor log: it has no taxel column; expected the 48 taxel columns " \
           "txl1_x, txl1_y, ..., txl16_z" in err
    assert "this is an episode's meta_data.csv" in err and "columns=0" not in err
    with pytest.raises(InputError, match=r"robot_state\.csv") as exc:
        read_xela_log(ep / "robot_state.csv")
    assert exc.value.field == "columns" and exc.value.value[0] == "position_panda_joint1"


def test_import_xela_help_prints(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["import", "xela", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "frequency_hz within 5 %" in " ".join(out.split()) and "--trial-id" in out
