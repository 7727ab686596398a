import json
import subprocess
import sys

from graspstate.cli import COMMAND_MODULES, build_parser, main
from graspstate.data.csv_io import export_trial


def test_every_subcommand_is_listed_and_has_help(capsys):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    names = set(sub.choices)
    assert {"import", "export", "dataset", "features"} <= names
    help_text = parser.format_help()
    for name in names:
        assert name in help_text
        code = None
        try:
            main([name, "--help"])
        except SystemExit as exc:
            code = exc.code
        assert code == 0
    assert len(COMMAND_MODULES) == len(set(COMMAND_MODULES))


def test_json_mode_prints_exactly_one_object(tmp_path, make_trial):
    export_trial(make_trial(), tmp_path / "src")
    cmd = [sys.executable, "-m", "graspstate"]
    done = subprocess.run([*cmd, "import", "csv", str(tmp_path / "src"), "--dataset",
                           str(tmp_path / "ds"), "--json"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["imported"][0]["trial_id"] == "trial_01"
    info = subprocess.run([*cmd, "dataset", "info", str(tmp_path / "ds"), "--json"],
                          capture_output=True, text=True)
    doc = json.loads(info.stdout)
    trial = doc["objects"]["rice_ball"]["trials"][0]
    assert trial == {**trial, "trial_id": "trial_01", "steps": 14, "label_source": "human",
                     "states": [0] * 3 + [1] * 6 + [2] * 5}
    feats = subprocess.run([*cmd, "features", str(tmp_path / "ds"), "--json"],
                           capture_output=True, text=True)
    u = json.loads(feats.stdout)["objects"]["rice_ball"]["trials"]["trial_01"]["u"]
    assert len(u) == 14 and all(0.0 <= v <= 1.0 for row in u for v in row)


def test_input_error_exits_2_with_one_line(tmp_path, capsys):
    assert main(["dataset", "info", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "no dataset.json" in err and err.count("\n") == 1


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    return err


def test_parse_objects_accepts_spaces_and_commas():
    import pytest

    from graspstate.cli.app import parse_objects
    from graspstate.errors import InputError

    for values in (["a", "b"], ["a,b"], ["a,", "b"], ["a", ",b"], "a, b"):
        assert parse_objects(values) == ["a", "b"]
    assert parse_objects(None, default=("x",)) == ["x"]
    with pytest.raises(InputError, match="at least one") as err:
        parse_objects([","])
    assert err.value.field == "--objects"
    with pytest.raises(InputError, match="named twice"):
        parse_objects(["a", "a"])
    with pytest.raises(InputError, match="no such object in the dataset") as err:
        parse_objects(["a", "c"], known=["a", "b"], where="DS", option="--object")
    assert (err.value.file, err.value.field, err.value.value) == ("DS", "--object", "c")


def test_comma_commands_take_space_separated_objects_too(tmp_path, make_trial, capsys):
    from graspstate.data.store import Dataset

    Dataset.create(tmp_path / "ds").add_trials(
        [make_trial(o, "trial_01") for o in ("rice_ball", "sandwich", "tofu_pack")])
    for objects in (["rice_ball", "sandwich"], ["rice_ball,sandwich"], ["rice_ball,", "sandwich"]):
        assert main(["features", str(tmp_path / "ds"), "--objects", *objects, "--json"]) == 0
        assert list(json.loads(capsys.readouterr().out)["objects"]) == ["rice_ball", "sandwich"]
    assert main(["export", "csv", str(tmp_path / "ds"), str(tmp_path / "out"), "--objects",
                 "rice_ball", "sandwich", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["exported"] == 2
    for argv in (["features", str(tmp_path / "ds")],
                 ["export", "csv", str(tmp_path / "ds"), str(tmp_path / "out2")]):
        assert main([*argv, "--objects", "rice_ball", "teapot"]) == 2
        assert "--objects='teapot'" in _one_error_line(capsys)
    assert not (tmp_path / "out2").exists()


def test_simulate_into_a_regular_file_is_an_input_error(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert main(["simulate", "--out", str(afile), "--trials", "1", "--no-video", "-q"]) == 2
    err = _one_error_line(capsys)
    assert str(afile) in err and "not a folder" in err
    assert afile.read_text() == "x"


def test_demo_checks_its_options_before_creating_anything(tmp_path, capsys):
    out = tmp_path / "D"
    for argv, field in ((["--trials", "0"], "--trials=0"), (["--trials", "1"], "--trials=1"),
                        (["--trials", "3"], "--trials=3"),
                        (["--control-trials", "0"], "--control-trials=0"),
                        (["--backend", "nope"], "--backend='nope'"),
                        (["--params", str(tmp_path / "missing.json")], "missing.json")):
        assert main(["demo", "--out", str(out), "-q", *argv]) == 2, argv
        assert field in _one_error_line(capsys)
        assert not out.exists(), argv



def test_a_negative_or_non_integer_seed_is_refused_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "o"
    for argv in (["control", "--sim", "--object", "rice_ball", "--seed", "-1",
                  "--runs", str(out)],
                 ["evaluate", "stability", str(tmp_path), "--seed", "-1", "--runs", str(out)],
                 ["demo", "--seed", "-1", "--out", str(out)],
                 ["tune", str(tmp_path), "--seed", "x", "--out", str(out)]):
        try:
            main(argv)
        except SystemExit as exc:
            assert exc.code == 2, argv
        else:
            raise AssertionError(f"{argv} was accepted")
        assert "argument --seed: must be" in capsys.readouterr().err
        assert not out.exists()
