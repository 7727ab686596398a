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
