import json
import subprocess
import sys

import pytest

from graspstate.cli import COMMAND_MODULES, build_parser, main
from graspstate.data.csv_io import export_trial
from graspstate.errors import InputError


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

    for values in (["a", "b"], ["a,b"], ["a,", "b"], ["a", ",b"], "a, b", "a b", " a\tb ",
                   ["a b"]):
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


def test_one_token_objects_do_not_swallow_the_positionals(tmp_path, make_trial, capsys):
    """features / export csv take one --objects token, as at 6ae0bfb: ``--objects a DS``
    leaves DS to the positional; commas (or spaces inside the token) separate names."""
    import pytest

    from graspstate.data.store import Dataset

    ds = str(tmp_path / "ds")
    Dataset.create(ds).add_trials(
        [make_trial(o, "trial_01") for o in ("rice_ball", "sandwich", "tofu_pack")])
    for value in ("rice_ball,sandwich", "rice_ball, sandwich", "rice_ball sandwich",
                  "rice_ball,sandwich,"):
        for argv in (["features", "--objects", value, ds], ["features", ds, "--objects", value]):
            assert main([*argv, "--json"]) == 0, argv
            assert list(json.loads(capsys.readouterr().out)["objects"]) == ["rice_ball",
                                                                             "sandwich"]
    assert main(["features", "--objects", "sandwich", ds, "--json"]) == 0
    assert list(json.loads(capsys.readouterr().out)["objects"]) == ["sandwich"]
    assert main(["export", "csv", "--objects", "rice_ball", ds, str(tmp_path / "out"),
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["exported"] == 1
    assert main(["export", "csv", ds, str(tmp_path / "out1"), "--objects", "rice_ball,sandwich",
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["exported"] == 2
    for argv in (["features", ds], ["export", "csv", ds, str(tmp_path / "out2")]):
        assert main([*argv, "--objects", "rice_ball,teapot"]) == 2
        assert "--objects='teapot'" in _one_error_line(capsys)
        with pytest.raises(SystemExit) as exc:  # two tokens: "teapot" is no option's value
            main([*argv, "--objects", "rice_ball", "teapot"])
        assert exc.value.code == 2
        assert "unrecognized arguments: teapot" in capsys.readouterr().err
    assert not (tmp_path / "out2").exists()


ONE_TOKEN = [  # took one comma-separated token at 6ae0bfb
    (["features", "--objects", "{}", "DS"], "dataset"),
    (["export", "csv", "--objects", "{}", "DS", "OUT"], "out"),
    (["evaluate", "stability", "--objects", "{}", "DS"], "dataset"),
    (["simulate", "--objects", "{}", "--out", "DS"], "out"),
    (["contact-sheet", "--objects", "{}", "--dataset", "DS"], "dataset"),
    (["control", "--sim", "--object", "{}", "--dataset", "DS"], "dataset"),
]
SEVERAL_TOKENS = [  # took nargs="+" at 6ae0bfb
    ["train", "DS", "--out", "M"], ["evaluate", "gsp", "DS"], ["video", "DS"],
    ["label", "DS"], ["evaluate", "sg", "DS"],
]


def test_objects_option_parses_as_each_command_always_did():
    import pytest

    from graspstate.cli.app import parse_objects

    parser = build_parser()
    for argv, positional in ONE_TOKEN:
        for value in ("a,b", "a, b", "a b", "a,b,"):
            args = parser.parse_args([v.format(value) for v in argv])
            assert parse_objects(args.objects) == ["a", "b"], argv
            assert str(getattr(args, positional)) in ("DS", "OUT"), argv
        with pytest.raises(SystemExit):
            parser.parse_args([v.format("a") for v in argv] + ["b"])
    for argv in SEVERAL_TOKENS:
        for objects in (["a", "b"], ["a,b"], ["a,", "b"], ["a, b"]):
            args = parser.parse_args([*argv, "--objects", *objects])
            assert parse_objects(args.objects) == ["a", "b"], argv
            assert str(args.dataset) == "DS"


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



def test_a_demo_rerun_replaces_only_the_demos_own_outputs(tmp_path):
    from graspstate.cli.commands_demo import DEMO_OUTPUTS, _prepare_out

    out = tmp_path / "D"
    out.mkdir()
    (out / "demo.json").write_text("{}")
    (out / "runs").mkdir()
    (out / "runs" / "old").write_text("x")
    (out / "stability.png").write_bytes(b"png")
    (out / "my_notes.txt").write_text("keep me")
    (out / ".git").mkdir()
    _prepare_out(out)
    assert sorted(p.name for p in out.iterdir()) == [".git", "my_notes.txt"]
    assert not any((out / name).exists() for name in DEMO_OUTPUTS)
    other = tmp_path / "E"
    other.mkdir()
    (other / "thesis.tex").write_text("x")
    with pytest.raises(InputError, match="not an earlier demo output"):
        _prepare_out(other)
    assert (other / "thesis.tex").exists()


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


def test_backend_options_of_another_backend_are_refused(tmp_path, make_trial, capsys):
    from graspstate.data.store import Dataset

    ds = tmp_path / "ds"
    Dataset.create(ds).add_trials([make_trial(trial_id=f"trial_0{i}", seed=i,
                                              annotate=i < 3) for i in range(1, 5)])
    for argv, shown in (
            (["label", str(ds), "--api-key", "sk-secret"], "--api-key:"),
            (["label", str(ds), "--timeout", "5"], "--timeout=5.0"),
            (["label", str(ds), "--timeout", "0"], "--timeout=0.0"),
            (["label", str(ds), "--base-url", "http://h/v1"], "--base-url='http://h/v1'"),
            (["label", str(ds), "--backend", "openai", "--upload", "files"], "--upload='files'"),
            (["evaluate", "sg", str(ds), "--backend", "openai", "--api-version", "v1"],
             "--api-version='v1'"),
            (["label", str(ds), "--backend", "gemini", "--max-frames", "8"], "--max-frames=8")):
        assert main([*argv, "-q"]) == 2, argv
        err = _one_error_line(capsys)
        assert shown in err and "only for --backend" in err and "sk-secret" not in err, err
    assert [len(t.annotations) for t in Dataset(ds).trials("rice_ball")] == [1, 1, 0, 0]


def test_control_options_of_the_other_mode_are_refused(tmp_path, capsys):
    runs = tmp_path / "runs"
    common = ["control", "--object", "rice_ball", "--model", str(tmp_path / "m"),
              "--runs", str(runs)]
    for mode, extra, field in (
            ("--robot", ["--camera"], "--camera"),
            ("--robot", ["--figure", "f.png"], "--figure='f.png'"),
            ("--robot", ["--trials", "2"], "--trials=2"),
            ("--robot", ["--trials", "0"], "--trials=0"),
            ("--sim", ["--trial-id", "x"], "--trial-id='x'"),
            ("--sim", ["--xela-url", "ws://h:1"], "--xela-url='ws://h:1'"),
            ("--sim", ["--xela-sensors", "3,4"], "--xela-sensors='3,4'"),
            ("--sim", ["--step-duration", "0.5"], "--step-duration=0.5"),
            ("--sim", ["--samples-per-step", "4"], "--samples-per-step=4")):
        argv = [*common, *([mode, "hsr"] if mode == "--robot" else [mode]), *extra]
        assert main(argv) == 2, argv
        err = _one_error_line(capsys)
        assert field in err and f"only with {'--sim' if mode == '--robot' else '--robot'}" \
            in err, err
    assert not runs.exists()


def test_robot_without_hsrb_interface_is_a_one_line_error(tmp_path, make_trial, capsys,
                                                          monkeypatch):
    from graspstate.predictor.gsp import GraspStatePredictor

    monkeypatch.setitem(sys.modules, "hsrb_interface", None)  # import raises ImportError
    GraspStatePredictor(n_units=40).fit("rice_ball", [make_trial(), make_trial(seed=2)]).save(
        tmp_path / "model")
    runs = tmp_path / "runs"
    assert main(["control", "--robot", "hsr", "--object", "rice_ball", "--model",
                 str(tmp_path / "model"), "--runs", str(runs)]) == 2
    err = _one_error_line(capsys)
    assert "--robot='hsr'" in err and "hsrb_interface" in err
    assert not runs.exists()
