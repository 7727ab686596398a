"""``graspstate train`` and ``graspstate evaluate gsp`` end to end on a small dataset."""

from __future__ import annotations

import json

import numpy as np
import pytest

from graspstate.cli import main
from graspstate.data.store import Dataset
from graspstate.predictor.gsp import GraspStatePredictor
from graspstate.predictor.params import load_params, save_params


@pytest.fixture
def dataset(tmp_path, make_trial):
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial(obj, f"trial_{i + 1:02d}", seed=i + 5 * k, grasp_step=2 + k + i % 2,
                              deform_step=8 + k - i % 2)
                   for k, obj in enumerate(["rice_ball", "sandwich"]) for i in range(4)])
    return tmp_path / "ds"


@pytest.fixture
def small_params(tmp_path):
    path = tmp_path / "params.json"
    save_params(path, dict(load_params(None), n_units=80))
    return path


def run_json(capsys, argv):
    code = main(argv)
    out = capsys.readouterr().out
    return code, json.loads(out)


def test_train_saves_a_model_that_predicts(tmp_path, dataset, small_params, capsys):
    code, payload = run_json(capsys, ["train", str(dataset), "--out", str(tmp_path / "m"),
                                      "--params", str(small_params), "--objects", "sandwich",
                                      "--json"])
    assert code == 0
    assert list(payload["objects"]) == ["sandwich"]
    # 4 trials x 13 one-step-ahead pairs, each trial also mirrored (the default)
    assert payload["params"]["mirror_fingers"] is True
    assert payload["objects"]["sandwich"]["n_pairs"] == 2 * 4 * 13
    model = GraspStatePredictor.load(tmp_path / "m")
    assert model.objects() == ["sandwich"] and model.esn_.W_.shape == (80, 80)
    trial = Dataset(dataset).load("sandwich", "trial_01")
    assert model.predict(trial).shape == (14,)


def test_train_text_says_whether_the_pairs_include_mirrors(tmp_path, dataset, small_params,
                                                          capsys):
    assert main(["train", str(dataset), "--out", str(tmp_path / "m"), "--params",
                 str(small_params), "--objects", "sandwich"]) == 0
    text = capsys.readouterr().out
    assert "mirrored fingers" in text and "104" in text and "swapped" in text
    plain = tmp_path / "plain.json"
    save_params(plain, dict(load_params(small_params), mirror_fingers=False))
    assert main(["train", str(dataset), "--out", str(tmp_path / "m2"), "--params",
                 str(plain), "--objects", "sandwich"]) == 0
    text = capsys.readouterr().out
    assert "mirrored" not in text and "swapped" not in text and "52" in text


def test_evaluate_predictability_json(dataset, small_params, capsys):
    code, res = run_json(capsys, ["evaluate", "gsp", str(dataset), "--params",
                                  str(small_params), "--json"])
    assert code == 0
    for obj in ("rice_ball", "sandwich"):
        r = res["per_object"][obj]
        assert {"accuracy", "f1", "iou_appropriate"} <= set(r)
        assert r["paper"]["accuracy"] == 1.0
        assert set(r["verdict"]) == {"force_threshold", "logistic_regression"}


def test_evaluate_predictability_text_names_every_missed_transition(dataset, small_params,
                                                                    capsys):
    assert main(["evaluate", "gsp", str(dataset), "--params", str(small_params), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert main(["evaluate", "gsp", str(dataset), "--params", str(small_params)]) == 0
    text = capsys.readouterr().out

    def said(pred, truth):
        return (f"predicted at step {pred}, labelled at step {truth}" if pred is not None
                else "never predicted (no step announced")

    expected = [f"{obj} {b['trial_id']}: {name} transition "
                f"{said(b[f'predicted_{name}_step'], b[f'{name}_step'])}"
                for obj, r in res["per_object"].items() for split in r["splits"]
                for b in split["boundaries"] for name in ("grasp", "deform")
                if b[f"predicted_{name}_step"] != b[f"{name}_step"]]
    lines = [line for line in text.splitlines()
             if " transition predicted at step " in line or " transition never " in line]
    # the 80-unit reservoir misses some transitions of this fixture (seeded): lines to check
    assert len(lines) == len(expected) > 0
    assert all(line.startswith(e) for line, e in zip(lines, expected, strict=True))
    assert len(expected) == sum(r["boundary_misses"][n]["missed"]
                                for r in res["per_object"].values() for n in ("grasp", "deform"))


def test_evaluate_adaptability_json_and_figure(tmp_path, dataset, small_params, capsys):
    fig = tmp_path / "a.png"
    code, res = run_json(capsys, ["evaluate", "gsp", str(dataset), "--protocol", "adaptability",
                                  "--params", str(small_params), "--figure", str(fig),
                                  "--no-baselines", "--json"])
    assert code == 0
    assert list(res["per_object"]["rice_ball"]) == ["1", "2", "3"]
    assert np.isfinite(res["per_object"]["rice_ball"]["3"]["iou_appropriate"])
    assert fig.read_bytes()[:4] == b"\x89PNG"


def test_bad_input_exits_2(tmp_path, dataset, small_params, make_trial, capsys):
    assert main(["evaluate", "gsp", str(dataset), "--objects", "tofu"]) == 2
    assert "tofu" in capsys.readouterr().err
    Dataset(dataset).add_trials([make_trial("sandwich", "trial_09", annotate=False)])
    assert main(["evaluate", "gsp", str(dataset), "--params", str(small_params)]) == 2
    assert "annotations" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**load_params(None), "format_version": 1, "leak_rate": 2}))
    assert main(["train", str(dataset), "--out", str(tmp_path / "m"), "--params",
                 str(bad)]) == 2
    assert "leak_rate" in capsys.readouterr().err


def _add_closed_loop_run(dataset, make_trial):
    """A trial as 'graspstate control' records it: extra["control"], no annotation."""
    from dataclasses import replace

    run = replace(make_trial("sandwich", "cl-s0-01", annotate=False, n_steps=6),
                  extra={"control": {"stop_reason": "excessive_next"}})
    Dataset(dataset).add_trials([run])


def test_evaluate_gsp_skips_closed_loop_runs_like_train(tmp_path, dataset, small_params,
                                                        make_trial, capsys):
    code, before = run_json(capsys, ["evaluate", "gsp", str(dataset), "--params",
                                     str(small_params), "--no-baselines", "--json"])
    assert code == 0
    _add_closed_loop_run(dataset, make_trial)
    code, after = run_json(capsys, ["evaluate", "gsp", str(dataset), "--params",
                                    str(small_params), "--no-baselines", "--json"])
    assert code == 0
    assert after["per_object"]["sandwich"]["accuracy"] == \
        before["per_object"]["sandwich"]["accuracy"]
    assert main(["evaluate", "gsp", str(dataset), "--params", str(small_params),
                 "--no-baselines", "--objects", "sandwich"]) == 0
    err = capsys.readouterr().err
    assert "sandwich: skipping 1 closed-loop run(s): cl-s0-01" in err
    assert main(["train", str(dataset), "--out", str(tmp_path / "m"), "--params",
                 str(small_params), "--objects", "sandwich"]) == 0
    err = capsys.readouterr().err
    assert "sandwich: skipping 1 closed-loop run(s): cl-s0-01" in err
    assert "unlabelled" not in err


def test_figure_only_with_adaptability(tmp_path, dataset, small_params, capsys):
    fig = tmp_path / "f.png"
    assert main(["evaluate", "gsp", str(dataset), "--params", str(small_params), "--figure",
                 str(fig)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
    assert "--figure" in err and "only with --protocol adaptability" in err
    assert not fig.exists()


@pytest.mark.parametrize("objects", [["rice_ball", "sandwich"], ["rice_ball,sandwich"],
                                     ["rice_ball,", "sandwich"]])
def test_objects_take_spaces_or_commas(tmp_path, dataset, small_params, capsys, objects):
    code, payload = run_json(capsys, ["train", str(dataset), "--out", str(tmp_path / "m"),
                                      "--params", str(small_params), "--objects", *objects,
                                      "--json"])
    assert code == 0 and list(payload["objects"]) == ["rice_ball", "sandwich"]


def test_unknown_object_names_the_option_and_value(dataset, capsys):
    assert main(["evaluate", "gsp", str(dataset), "--objects", "sandwich,tofu"]) == 2
    err = capsys.readouterr().err
    assert "--objects='tofu'" in err and str(dataset) in err and err.count("\n") == 1


def _one_line_error(capsys) -> str:
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert captured.out == "" and err.startswith("error: ") and "\n" not in err
    return err


def test_train_refuses_an_out_that_is_or_lies_under_a_file(tmp_path, dataset, small_params,
                                                           capsys):
    afile = tmp_path / "afile"
    afile.write_text("not a model")
    base = ["train", str(dataset), "--params", str(small_params), "--objects", "sandwich"]
    assert main([*base, "--out", str(afile / "m")]) == 2
    err = _one_line_error(capsys)
    assert f"{afile}: --out='{afile / 'm'}': is not a folder" in err
    assert main([*base, "--out", str(afile)]) == 2
    err = _one_line_error(capsys)
    assert f"{afile}: --out: exists and is not a folder" in err
    assert afile.read_text() == "not a model"


@pytest.mark.parametrize("where", ["folder", "under_a_file", "default_is_a_folder"])
def test_adaptability_figure_path_is_checked_before_the_evaluation(tmp_path, dataset,
                                                                   small_params, capsys,
                                                                   monkeypatch, where):
    afile = tmp_path / "afile"
    afile.write_text("x")
    (tmp_path / "adir").mkdir()
    args = ["evaluate", "gsp", str(dataset), "--protocol", "adaptability", "--params",
            str(small_params), "--no-baselines", "--json"]
    if where == "folder":
        args += ["--figure", str(tmp_path / "adir")]
        expected = f"{tmp_path / 'adir'}: --figure: is a folder; give the PNG file to write"
    elif where == "under_a_file":
        args += ["--figure", str(afile / "x.png")]
        expected = f"{afile}: --figure='{afile / 'x.png'}': is not a folder"
    else:
        monkeypatch.chdir(tmp_path)
        (tmp_path / "gsp_adaptability.png").mkdir()
        expected = "gsp_adaptability.png: --figure: is a folder"
    assert main(args) == 2
    assert expected in _one_line_error(capsys)
    assert afile.read_text() == "x" and not any((tmp_path / "adir").iterdir())


def test_predictability_text_says_when_a_transition_was_never_predicted(tmp_path, make_trial,
                                                                         capsys):
    # three trials deform only at their last step and one at step 4: held out, the second
    # trial is never announced excessive (the readout's score stays below 1.5; seeded)
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial("rice_ball", f"trial_{i + 1:02d}", seed=i, grasp_step=g,
                              deform_step=d)
                   for i, (g, d) in enumerate([(2, 13), (3, 13), (2, 13), (3, 4)])])
    params = tmp_path / "params.json"
    save_params(params, dict(load_params(None), n_units=120))
    args = ["evaluate", "gsp", str(ds.root), "--params", str(params), "--no-baselines"]
    code, res = run_json(capsys, [*args, "--json"])
    assert code == 0
    (b,) = [b for split in res["per_object"]["rice_ball"]["splits"]
            for b in split["boundaries"] if b["trial_id"] == "trial_02"]
    assert b["predicted_deform_step"] is None and b["deform_step"] == 13
    assert main(args) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert ("rice_ball trial_02: deform transition never predicted (no step announced "
            "excessive), labelled at step 13") in text
    assert "step None" not in text


def test_train_reports_each_objects_force_ladder_and_warns_of_two(tmp_path, make_trial,
                                                                   small_params, capsys):
    from dataclasses import replace

    from graspstate.data.trial import DEFAULT_FORCE_STEPS_N

    ladder_02 = tuple(round(0.2 * k, 1) for k in range(1, 15))
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial("cup", "t1", seed=1), make_trial("cup", "t2", seed=2),
                   make_trial("box", "t1", seed=3),
                   replace(make_trial("box", "t2", seed=4), force_steps_N=ladder_02)])
    code = main(["train", str(ds.root), "--out", str(tmp_path / "m"), "--params",
                 str(small_params), "--json"])
    captured = capsys.readouterr()
    assert code == 0
    objects = json.loads(captured.out)["objects"]
    assert objects["cup"]["force_steps_N"] == list(DEFAULT_FORCE_STEPS_N)
    assert objects["box"]["force_steps_N"] is None
    assert ("box: the readout was trained on trials with different force ladders"
            in captured.err and "the controller refuses such a readout" in captured.err)


def test_train_warns_when_the_training_steps_lasted_very_differently(tmp_path, make_trial,
                                                                      small_params, capsys):
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial("cup", "t1", seed=1, dt=0.2),    # 1 s steps
                   make_trial("cup", "t2", seed=2, dt=0.08)])  # 0.4 s steps
    code = main(["train", str(ds.root), "--out", str(tmp_path / "m"), "--params",
                 str(small_params), "--json"])
    captured = capsys.readouterr()
    assert code == 0
    assert json.loads(captured.out)["objects"]["cup"]["step_duration_s"] == \
        pytest.approx([1.0, 0.4])
    assert ("cup: the training trials' steps lasted 0.40-1.00 s; `control --robot` holds "
            "the median, 0.70 s, more than 25% off some of them") in captured.err
