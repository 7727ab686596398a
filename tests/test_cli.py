import json
import subprocess
import sys
from pathlib import Path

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



def test_demo_takes_the_backend_options_of_label(tmp_path, capsys, monkeypatch):
    # "demo --backend gemini" said "set GEMINI_API_KEY or pass --api-key", and then
    # "demo --backend gemini --api-key X" was "unrecognized arguments: --api-key X"; there was
    # no --base-url either, so "--backend openai" could not reach a local server
    from graspstate.cli import commands_demo

    monkeypatch.delenv("GEMINI_API_KEY", raising=False)
    monkeypatch.delenv("GOOGLE_API_KEY", raising=False)
    out = tmp_path / "D"
    assert main(["demo", "--out", str(out), "-q", "--backend", "gemini"]) == 2
    assert "--api-key" in _one_error_line(capsys)
    for argv, words in ((["--backend", "heuristic", "--api-key", "k"],
                         ("--api-key", "only for --backend gemini or openai")),
                        (["--base-url", "http://127.0.0.1:9/v1"],
                         ("--base-url", "only for --backend gemini or openai")),
                        (["--backend", "openai", "--api-key", "k", "--temperature", "5"],
                         ("--backend='openai'", "temperature")),
                        (["--backend", "gemini", "--api-key", "k", "--max-frames", "8"],
                         ("--max-frames", "only for --backend openai"))):
        assert main(["demo", "--out", str(out), "-q", *argv]) == 2, argv
        err = _one_error_line(capsys)
        assert all(w in err for w in words), (argv, err)
        assert not out.exists(), argv
    # the options reach the backend the demo runs with (the run itself is replaced here)
    seen = {}

    def fake_run_demo(out, **kw):
        seen.update(kw)
        return {"out": str(out)}

    monkeypatch.setattr(commands_demo, "run_demo", fake_run_demo)
    assert main(["demo", "--out", str(out), "--json", "--backend", "openai", "--api-key", "k",
                 "--base-url", "http://127.0.0.1:9/v1", "--model", "local-vlm",
                 "--max-frames", "8", "--timeout", "5"]) == 0
    backend = seen["backend"]
    assert (backend.name, backend.model, backend.max_frames) == ("openai", "local-vlm", 8)
    assert str(backend.client.base_url).rstrip("/") == "http://127.0.0.1:9/v1"
    assert backend.client.api_key == "k"
    capsys.readouterr()
    # the same definitions as label's, so the two cannot drift apart
    from graspstate.cli import build_parser

    def options(command):
        sub = next(a for a in build_parser()._actions if a.dest == "command").choices[command]
        return {o: a for a in sub._actions for o in a.option_strings}

    def definition(action):
        return {k: v for k, v in vars(action).items() if k != "container"}

    demo, label = options("demo"), options("label")
    for option in commands_demo.BACKEND_OPTIONS:
        assert definition(demo[option]) == definition(label[option]), option


def _tree(root):
    return {str(p.relative_to(root)): p.read_bytes() if p.is_file() else None
            for p in sorted(root.rglob("*"))}


def test_a_demo_rerun_replaces_only_the_demos_own_outputs(tmp_path, make_trial, monkeypatch,
                                                          stub_demo_training):
    from graspstate.cli.commands_demo import DEMO_OUTPUTS, run_demo

    _stub_demo_stages(monkeypatch, make_trial, fail_after=2)
    out = tmp_path / "D"
    out.mkdir()
    (out / "demo.json").write_text("{}")
    (out / "runs").mkdir()
    (out / "runs" / "old").write_text("x")
    (out / "stability.png").write_bytes(b"old png")
    (out / "my_notes.txt").write_text("keep me")
    (out / ".git").mkdir()
    report = run_demo(out, n_trials=4)
    assert sorted(p.name for p in out.iterdir()) == sorted([".git", "my_notes.txt",
                                                            *DEMO_OUTPUTS])
    assert not (out / "runs" / "old").exists()
    assert (out / "stability.png").read_bytes() == b"png"
    assert json.loads((out / "demo.json").read_text())["seed"] == 0
    assert (out / "my_notes.txt").read_text() == "keep me"
    # the report names where the outputs are, not where they were built
    assert report["dataset"] == str(out / "dataset")
    assert report["stability_figure"] == str(out / "stability.png")
    other = tmp_path / "E"
    other.mkdir()
    (other / "thesis.tex").write_text("x")
    with pytest.raises(InputError, match="not an earlier demo output"):
        run_demo(other, n_trials=4)
    assert sorted(p.name for p in other.iterdir()) == ["thesis.tex"]


def test_an_interrupted_demo_keeps_the_earlier_outputs_and_its_leftovers_are_replaced(
        tmp_path, make_trial, monkeypatch, stub_demo_training):
    # a rerun deleted the earlier outputs first: interrupted, only dataset/ and field/ were
    # left, and the next run refused the folder ("not an earlier demo output")
    import graspstate.cli.commands_demo as demo
    import graspstate.evaluation.stability as st

    _stub_demo_stages(monkeypatch, make_trial, fail_after=2)
    finished = st.run_stability
    out = tmp_path / "D"
    demo.run_demo(out, seed=1, n_trials=4)
    before = _tree(out)

    def interrupted(*a, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(st, "run_stability", interrupted)
    with pytest.raises(KeyboardInterrupt):
        demo.run_demo(out, seed=2, n_trials=4)
    assert _tree(out) == before                       # nothing lost, nothing left over
    with pytest.raises(KeyboardInterrupt):
        demo.run_demo(tmp_path / "new" / "F", n_trials=4)
    assert not (tmp_path / "new" / "F").exists()     # a folder it made goes with it

    # a run killed outright (no cleanup) leaves its staging folder: recognised and replaced
    monkeypatch.setattr(st, "run_stability", finished)
    for folder in (tmp_path / "G", out):  # alone, and beside an earlier demo's outputs
        (folder / demo.STAGING / "dataset").mkdir(parents=True)
        (folder / demo.STAGING / "dataset" / "half").write_text("x")
        demo.run_demo(folder, seed=3, n_trials=4)
        assert not (folder / demo.STAGING).exists()
        assert json.loads((folder / "demo.json").read_text())["seed"] == 3
        assert sorted(p.name for p in folder.iterdir()) == sorted(demo.DEMO_OUTPUTS)

    # stopped while moving its complete outputs in: the next run finishes that move first, so
    # the outputs are a complete demo's whenever that next run is interrupted in turn
    real_replace = demo.os.replace
    moves = []

    def replace_then_stop(src, dst):  # stopped at the 4th move: the earlier field/ set aside
        if Path(dst).parent in (out, out / demo.REPLACED):
            moves.append(src)
            if len(moves) == 4:
                raise KeyboardInterrupt
        real_replace(src, dst)

    monkeypatch.setattr(demo.os, "replace", replace_then_stop)
    with pytest.raises(KeyboardInterrupt):
        demo.run_demo(out, seed=4, n_trials=4)
    monkeypatch.setattr(demo.os, "replace", real_replace)
    assert (out / demo.STAGING / "demo.json").is_file() and not (out / "field").exists()
    monkeypatch.setattr(st, "run_stability", interrupted)
    with pytest.raises(KeyboardInterrupt):
        demo.run_demo(out, seed=5, n_trials=4)
    assert json.loads((out / "demo.json").read_text())["seed"] == 4
    assert sorted(p.name for p in out.iterdir()) == sorted(demo.DEMO_OUTPUTS)


def test_a_folder_an_older_demo_left_half_written_gets_a_hint(tmp_path, capsys):
    out = tmp_path / "D"
    (out / "dataset").mkdir(parents=True)
    (out / "field").mkdir()
    assert main(["demo", "--out", str(out), "-q"]) == 2
    err = _one_error_line(capsys)
    assert "not an earlier demo output" in err and "no demo.json" in err
    assert sorted(p.name for p in out.iterdir()) == ["dataset", "field"]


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
            ("--robot", ["--seed", "3"], "--seed=3"),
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


def _unannotated_dataset(tmp_path, make_trial, n=3):
    from graspstate.data.store import Dataset

    ds = tmp_path / "ds"
    Dataset.create(ds).add_trials([make_trial("box", f"ep_{i}", seed=i, annotate=False)
                                   for i in range(1, n + 1)])
    return ds


def test_annotate_adds_the_human_label_that_train_and_label_use(tmp_path, make_trial, capsys):
    """Imported recordings (XELA, rosbag) carry no annotation: the CLI must be able to add
    the human one, without an export / edit trial.json / re-import round trip."""
    from graspstate.data.store import Dataset

    ds = _unannotated_dataset(tmp_path, make_trial)
    # step k of the synthetic trial ends at 1.0 * (k + 1) s (5 samples of 0.2 s)
    assert main(["annotate", str(ds), "box", "ep_1", "--t-grasp", "3.5", "--t-deform", "9.5",
                 "--author", "ana", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["annotation"]["source"] == "human" and doc["annotation"]["author"] == "ana"
    assert doc["states"] == [0] * 3 + [1] * 6 + [2] * 5
    assert main(["annotate", str(ds), "box", "ep_2", "--t-grasp", "2.5", "--t-deform", "10.5",
                 "--author", "ana", "-q"]) == 0
    assert "human annotation by ana" in capsys.readouterr().out
    # a correction is a new annotation; the newest human one is the label
    assert main(["annotate", str(ds), "box", "ep_2", "--t-grasp", "3.5", "--t-deform", "9.5",
                 "--author", "ana", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["human_annotations"] == 2
    assert main(["dataset", "info", str(ds), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["objects"]["box"]["trials"]
    assert [r["label_source"] for r in rows] == ["human", "human", None]
    assert rows[1]["states"] == [0] * 3 + [1] * 6 + [2] * 5
    assert main(["train", str(ds), "--out", str(tmp_path / "m"), "-q", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["objects"]["box"]["label_sources"] == {
        "human": 2}
    before = [len(t.annotations) for t in Dataset(ds).trials("box")]
    for obj, tid, t_grasp, t_deform, shown in (
            ("boxx", "ep_1", "3.5", "9.5", "object='boxx': no such object in the dataset "
                                           "(known: box)"),
            ("box", "ep_9", "3.5", "9.5", "trial_id='ep_9': no such trial of 'box' (known: "
                                          "ep_1, ep_2, ep_3)"),
            ("box", "ep_1", "3.5", "99", "--t-deform=99.0: outside the trial"),
            ("box", "ep_1", "-1", "9.5", "--t-grasp=-1.0: outside the trial"),
            ("box", "ep_1", "3.5", "1.0", "--t-deform=1.0: t_deform_s is before")):
        assert main(["annotate", str(ds), obj, tid, "--t-grasp", t_grasp, "--t-deform",
                     t_deform, "--author", "ana"]) == 2, (obj, tid)
        err = _one_error_line(capsys)
        assert shown in err, err
    assert [len(t.annotations) for t in Dataset(ds).trials("box")] == before


def test_missing_labels_errors_name_the_command_that_adds_them(tmp_path, make_trial, capsys):
    ds = _unannotated_dataset(tmp_path, make_trial)
    assert main(["label", str(ds), "-q"]) == 2
    err = _one_error_line(capsys)
    assert "graspstate annotate" in err and "--shots=2" in err and "--shots 0" in err, err
    assert main(["train", str(ds), "--out", str(tmp_path / "m"), "-q"]) == 2
    assert "graspstate annotate" in _one_error_line(capsys)
    assert main(["evaluate", "gsp", str(ds), "-q"]) == 2
    assert "graspstate annotate" in _one_error_line(capsys)
    for tid in ("ep_1", "ep_2", "ep_3"):
        assert main(["annotate", str(ds), "box", tid, "--t-grasp", "3.5", "--t-deform", "9.5",
                     "--author", "ana", "-q"]) == 0
    capsys.readouterr()
    assert main(["evaluate", "gsp", str(ds), "-q"]) == 2  # 3 trials, 4 folds by default
    err = _one_error_line(capsys)
    assert "trials=3" in err and "--folds 3" in err, err


def _xela_episode(folder, rows=42):
    import numpy as np

    folder.mkdir(parents=True)
    header = ",".join(f"txl{i}_{a}" for i in range(1, 17) for a in "xyz")
    rng = np.random.default_rng(0)
    for name in ("xela_sensor1.csv", "xela_sensor2.csv"):
        data = 37400 + rng.integers(-3, 4, size=(rows, 48))
        (folder / name).write_text(header + "\n" + "\n".join(
            ",".join(str(v) for v in row) for row in data) + "\n")
    (folder / "meta_data.csv").write_text("object_name,frequency_hz\n7,40.0\n")
    return folder


def test_import_xela_mistakes_name_the_options_to_use(tmp_path, capsys):
    root = tmp_path / "logs"
    _xela_episode(root / "ep_a")
    _xela_episode(root / "ep_b")
    ds = tmp_path / "ds"
    common = ["import", "xela", "--object", "box", "--dataset", str(ds)]
    for argv, shown in (
            ([str(root / "ep_a")], ["--force-log", "--commanded-ramp"]),
            ([str(root / "ep_a"), "--commanded-ramp", "--force-log", "f.csv"],
             ["--force-log='f.csv'", "not both"]),
            ([str(root / "ep_a"), "--commanded-ramp", "--rate-hz", "0"], ["--rate-hz=0.0"]),
            ([str(root), "--commanded-ramp"], ["2 episode folder(s)", "ep_a, ep_b"]),
            ([str(root / "ep_c"), "--commanded-ramp"], ["no such episode folder"]),
            ([str(root / "ep_a" / "meta_data.csv"), "--commanded-ramp"], ["not a folder"])):
        assert main([*common, *argv]) == 2, argv
        err = _one_error_line(capsys)
        assert all(s in err for s in shown), err
    assert main(["import", "xela", "--object", "rice ball", "--dataset", str(ds),
                 str(root / "ep_a"), "--commanded-ramp"]) == 2
    assert "--object='rice ball'" in _one_error_line(capsys)
    assert not ds.exists()
    assert main([*common, str(root / "ep_a"), str(root / "ep_b"), "--commanded-ramp",
                 "--json"]) == 0
    assert [t["steps"] for t in json.loads(capsys.readouterr().out)["imported"]] == [14, 14]


def test_a_mistyped_option_gets_the_subcommands_usage_and_a_suggestion(tmp_path, capsys):
    for argv, usage, hint in (
            (["import", "xela", "EP", "--object", "box", "--dataset", "DS", "--comanded-ramp"],
             "usage: graspstate import xela", "did you mean --commanded-ramp?"),
            (["dataset", "info", "DS", "--jsn"], "usage: graspstate dataset info",
             "did you mean --json?"),
            (["features", "DS", "extra"], "usage: graspstate features", None)):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert usage in err and "unrecognized arguments" in err, err
        assert hint is None or hint in err, err
    assert not (tmp_path / "DS").exists()


def test_a_list_option_that_swallowed_the_dataset_says_how_to_write_it(capsys):
    """``evaluate gsp --objects rice_ball DS`` took DS for an object name and said only
    'the following arguments are required: dataset'."""
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "gsp", "--objects", "rice_ball", "DS"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "required: dataset" in err
    assert ("--objects takes every word after it: put the positional arguments first, or end "
            "the list with --") in err
    # an option after "--" is not a typo of itself
    with pytest.raises(SystemExit):
        main(["evaluate", "gsp", "--objects", "rice_ball", "--", "DS", "--no-baselines"])
    err = capsys.readouterr().err
    assert "--no-baselines comes after --, which ends the options" in err
    assert "did you mean --no-baselines" not in err
    # a command without such an option keeps argparse's message as it is
    with pytest.raises(SystemExit):
        main(["features"])
    assert capsys.readouterr().err.rstrip().endswith("required: dataset")


def test_export_csv_says_which_supervisor_labels_it_leaves_out(tmp_path, make_trial, capsys):
    from graspstate.data.store import Dataset
    from graspstate.data.trial import Annotation

    ds = tmp_path / "ds"
    Dataset.create(ds).add_trials([make_trial("box", "ep_1"),
                                   make_trial("box", "ep_2", annotate=False)])
    Dataset(ds).add_annotation("box", "ep_2", Annotation(3.5, 9.5, "supervisor:heuristic:x",
                                                         "graspstate"))
    assert main(["export", "csv", str(ds), str(tmp_path / "out"), "--json"]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert doc["exported"] == 2 and doc["supervisor_labels_not_exported"] == ["box/ep_2"]
    assert "box/ep_2" in captured.err and "human annotation only" in captured.err


def test_contact_sheet_takes_a_trial_id_such_as_a_closed_loop_run(tmp_path, make_trial,
                                                                   capsys):
    import numpy as np

    from graspstate.data.camera import write_mp4
    from graspstate.data.store import Dataset

    trial = make_trial("rice_ball", "cl-s0-01")
    frames = [np.full((120, 160, 3), 15 * k, np.uint8) for k in range(15)]
    trial.camera_path = write_mp4(tmp_path / "cam.mp4", frames,
                                  list(np.linspace(0.0, trial.duration_s, 15)))
    Dataset.create(tmp_path / "runs").add_trials([trial])
    runs, png = str(tmp_path / "runs"), tmp_path / "sheet.png"
    # was: "argument --trial: invalid int value", so runs named cl-s0-NN had no sheet
    assert main(["contact-sheet", "--dataset", runs, "--trial", "cl-s0-01", "--out", str(png),
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["trial_id"] == "cl-s0-01" and png.is_file()
    assert main(["contact-sheet", "--dataset", runs, "--trial", "1", "--out", str(png)]) == 2
    assert "no such trial (it has: cl-s0-01)" in _one_error_line(capsys)
    assert main(["contact-sheet", "--trial", "cl-s0-01", "--out", str(png)]) == 2
    assert "a trial id needs --dataset" in _one_error_line(capsys)


def test_stability_table_compares_all_objects_with_the_paper_only_for_its_three_objects():
    import io

    import numpy as np
    from rich.console import Console

    from graspstate.cli.commands_control import _render
    from graspstate.evaluation.stability import summarize

    def all_objects_row(objects):
        entries = [{"object": o, "_truth": np.array([0, 1, 1, 2]), "_pred": np.array([0, 1, 2, 2]),
                    "in_appropriate_interval": True, "transport_success": True}
                   for o in objects]
        report = {"trials": [], **summarize(entries)}
        buf = io.StringIO()
        _render(Console(file=buf, width=400), report)
        return next(line for line in buf.getvalue().splitlines() if "all objects" in line)

    # was "0.98": the paper's mean over three objects beside a rice ball alone
    assert "0.98" not in all_objects_row(["rice_ball"])
    assert "0.98" in all_objects_row(["rice_ball", "sandwich", "paper_cup"])


def _stub_demo_stages(monkeypatch, make_trial, fail_after: int):
    """run_demo's stages replaced by fast stand-ins: a synthetic "simulated" dataset, a
    supervisor that labels ``fail_after`` trials per object exactly and fails the rest, and
    canned SG results; the predictor stages are the ``stub_demo_training`` fixture's (the
    stages have tests of their own)."""
    import graspstate.evaluation.sg as sg
    import graspstate.sim as sim
    import graspstate.supervisor.runner as runner
    from graspstate.data.store import Dataset
    from graspstate.data.trial import Annotation

    def simulate_dataset(out, objects, n_trials, seed):
        trials = []
        for obj in objects:
            for i in range(n_trials):
                t = make_trial(obj, f"trial_{i + 1:02d}", seed=i, grasp_step=2 + i % 2,
                               deform_step=8 + i % 3)
                a = t.annotations[0]
                t.extra = {"ground_truth": {"t_grasp_s": a.t_grasp_s,
                                            "t_deform_s": a.t_deform_s, "seed": 1000 + i}}
                trials.append(t)
        ds = Dataset.create(out)
        ds.add_trials(trials)
        return ds

    def label_dataset(field, backend, shots):
        summary = runner.RunSummary(backend.name, backend.model, shots)
        for obj in field.objects():
            todo = [t for t in field.trials(obj) if t.human_annotation is None]
            summary.per_object[obj] = {"trials": len(todo) + shots, "targets": len(todo)}
            for j, t in enumerate(todo):
                gt = t.ground_truth
                if j < fail_after:
                    field.add_annotation(obj, t.trial_id, Annotation(
                        gt["t_grasp_s"], gt["t_deform_s"], "supervisor:heuristic:x", "sg"))
                    summary.labelled += 1
                else:
                    summary.failures.append({"object": obj, "trial_id": t.trial_id,
                                             "reason": "invalid JSON"})
        summary.targets = sum(v["targets"] for v in summary.per_object.values())
        return summary

    cell = {"accuracy": 0.5, "f1": 0.5, "failed": 1 if fail_after < 2 else 0}

    monkeypatch.setattr(sim, "simulate_dataset", simulate_dataset)
    def evaluate_sg(ds, backend, shots):
        cells = len(ds.objects()) * len(shots)
        failures = [{"reason": "invalid JSON"}] * (cell["failed"] * cells)
        return {"per_object": {o: {str(k): cell for k in shots} for o in ds.objects()},
                "mean": {}, "paper": sg.PAPER_TABLE, "targets": 3 * cells,
                "failures": failures,
                "failure_reasons": {"invalid JSON": len(failures)} if failures else {}}

    monkeypatch.setattr(sg, "evaluate_sg", evaluate_sg)
    monkeypatch.setattr(runner, "label_dataset", label_dataset)



def test_the_demo_counts_a_failed_supervisor_label_and_says_what_it_trained_on(
        tmp_path, make_trial, monkeypatch, stub_demo_training):
    # a label the supervisor could not give (a VLM's invalid reply) crashed the demo after
    # the whole SG evaluation: the -1 "no label" states reached macro F1's confusion matrix
    import io

    from rich.console import Console

    from graspstate.cli.commands_demo import _render, run_demo

    _stub_demo_stages(monkeypatch, make_trial, fail_after=1)
    notes: list[str] = []

    class Notes:
        info = staticmethod(notes.append)

    report = run_demo(tmp_path / "D", n_trials=5, output=Notes())
    rice = report["field_labels"]["vs_ground_truth"]["rice_ball"]
    # 5 trials: 2 human anchors; the supervisor labelled 1 exactly and failed on 2, which
    # count as wrong on every step (the SG evaluation's rule)
    assert (rice["labelled"], rice["failed"]) == (1, 2)
    assert rice["accuracy"] == pytest.approx(1 / 3)
    # the GSP was trained on 2 human + 1 supervisor label per object, not "2 + 2"
    assert any("2 human + 1 supervisor" in n for n in notes), notes
    buf = io.StringIO()
    _render(Console(file=buf, width=300), report)
    row = next(x for x in buf.getvalue().splitlines() if "rice_ball" in x and "0.33" in x)
    cells = [c.strip() for c in row.split("│")[1:-1]]
    assert cells[:4] == ["rice_ball", "1", "2", "0.33"]
    # the SG evaluation's failed labels (counted as wrong) are said too: 1 per cell here
    assert "9 SG evaluation labels failed (counted as wrong on every step)" in buf.getvalue()


def test_from_runs_refuses_the_options_it_would_ignore(tmp_path, capsys):
    # ``--from-runs`` runs nothing: a --seed, --trials, --model... given with it used to be
    # dropped without a word, so "--from-runs --seed 1" reported every stored run
    from graspstate.data.store import Dataset

    runs = tmp_path / "runs"
    Dataset.create(runs)
    base = ["evaluate", "stability", str(tmp_path / "DS"), "--from-runs", "--runs", str(runs)]
    for extra, field in ((["--seed", "1"], "--seed=1"), (["--trials", "5"], "--trials=5"),
                         (["--model", str(tmp_path / "M")], "--model"),
                         (["--camera"], "--camera"), (["--max-force", "1.0"], "--max-force")):
        assert main([*base, *extra]) == 2, extra
        err = _one_error_line(capsys)
        assert field in err and "--from-runs" in err, err
    assert main(base) == 2                      # nothing stored: the report's own error
    assert "no closed-loop trial stored here" in _one_error_line(capsys)


def test_evaluate_stability_help_promises_the_png_only_with_figure(capsys):
    # the help said "table + PNG"; without --figure no PNG is written
    with pytest.raises(SystemExit):
        main(["evaluate", "stability", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "table + PNG" not in text and "PNG with --figure" in text
