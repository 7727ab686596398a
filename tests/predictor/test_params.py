"""The hyperparameter file."""

from __future__ import annotations

import json

import pytest

from graspstate.errors import FormatVersionError, InputError
from graspstate.predictor.params import check_params, load_params, save_params


def test_paper_defaults():
    p = load_params(None)
    assert p == {"n_units": 628, "input_scaling": 0.671, "spectral_radius": 0.366,
                 "sparsity": 0.816, "sparsity_meaning": "fraction_zero", "leak_rate": 0.808,
                 "ridge": 0.0045, "encoding": "ordinal", "seed": 0, "mirror_fingers": True,
                 "input_connectivity": 1.0, "bias_scaling": 1.0}


def test_reservoir_settings_are_optional_and_range_checked(tmp_path):
    base = {k: v for k, v in load_params(None).items()
            if k not in ("input_connectivity", "bias_scaling")}
    assert check_params(base)["input_connectivity"] == 1.0
    assert check_params(base)["bias_scaling"] == 1.0
    rpy = check_params(dict(base, input_connectivity=0.1, bias_scaling=0))
    assert (rpy["input_connectivity"], rpy["bias_scaling"]) == (0.1, 0.0)
    for key, value in (("input_connectivity", 0.0), ("input_connectivity", 1.5),
                       ("bias_scaling", -1.0), ("bias_scaling", "none")):
        with pytest.raises(InputError) as err:
            check_params(dict(base, **{key: value}), file=tmp_path / "p.json")
        assert "p.json" in str(err.value) and key in str(err.value)


def test_mirror_fingers_is_optional_and_must_be_a_boolean(tmp_path):
    base = {k: v for k, v in load_params(None).items() if k != "mirror_fingers"}
    assert check_params(base)["mirror_fingers"] is True   # the package default
    assert check_params(dict(base, mirror_fingers=False))["mirror_fingers"] is False
    with pytest.raises(InputError) as err:
        check_params(dict(base, mirror_fingers="yes"), file=tmp_path / "p.json")
    msg = str(err.value)
    assert "p.json" in msg and "mirror_fingers" in msg and "'yes'" in msg


def test_round_trip_keeps_extra_keys(tmp_path):
    p = dict(load_params(None), n_units=100, encoding="onehot")
    save_params(tmp_path / "p.json", p, source="optuna", trial=12)
    assert load_params(tmp_path / "p.json") == p
    assert json.loads((tmp_path / "p.json").read_text())["trial"] == 12


@pytest.mark.parametrize(("key", "value"), [("leak_rate", 0.0), ("leak_rate", 1.2),
                                            ("n_units", 2.5), ("encoding", "softmax"),
                                            ("sparsity", -0.1), ("ridge", "big"),
                                            ("sparsity_meaning", "density")])
def test_bad_values_name_the_field(tmp_path, key, value):
    obj = {"format": "graspstate-gsp-params", "format_version": 1, **load_params(None),
           key: value}
    (tmp_path / "p.json").write_text(json.dumps(obj))
    with pytest.raises(InputError) as err:
        load_params(tmp_path / "p.json")
    assert key in str(err.value) and "p.json" in str(err.value)


def test_missing_key_and_version(tmp_path):
    obj = {"format_version": 1, **load_params(None)}
    del obj["ridge"]
    (tmp_path / "a.json").write_text(json.dumps(obj))
    with pytest.raises(InputError, match="ridge"):
        load_params(tmp_path / "a.json")
    (tmp_path / "b.json").write_text(json.dumps({**load_params(None), "format_version": 9}))
    with pytest.raises(FormatVersionError, match="format_version"):
        load_params(tmp_path / "b.json")
    with pytest.raises(InputError, match="no such file"):
        load_params(tmp_path / "none.json")


@pytest.mark.parametrize("key", ["input_scaling", "spectral_radius", "ridge", "bias_scaling"])
@pytest.mark.parametrize("text", ["Infinity", "1e400", "NaN", "1" + "0" * 400])
def test_non_finite_values_are_refused(tmp_path, key, text):
    # json reads these as floats (or an int beyond float range); an infinite input scaling
    # or spectral radius made the reservoir raise ZeroDivisionError, an infinite ridge made
    # every prediction NaN and every decoded state -9223372036854775808
    obj = {"format": "graspstate-gsp-params", "format_version": 1, **load_params(None),
           key: 0.5}
    text_obj = json.dumps(obj).replace(f'"{key}": 0.5', f'"{key}": {text}')
    (tmp_path / "p.json").write_text(text_obj)
    with pytest.raises(InputError, match=rf"{key}=.*must be a finite number") as err:
        load_params(tmp_path / "p.json")
    assert "p.json" in str(err.value)


def test_a_reservoir_too_large_for_this_machine_is_refused_before_it_is_built(tmp_path,
                                                                              monkeypatch):
    """n_units 100000 (a typo for 1000) spent minutes filling all memory (W alone ~110 GiB)
    until the system killed the process; now the parameter file is refused at once."""
    import numpy as np

    from graspstate.predictor import esn

    assert esn.available_memory_bytes() is None or esn.available_memory_bytes() > 0
    params = {**load_params(None), "n_units": 100000}
    if esn.available_memory_bytes() is None:
        pytest.skip("no /proc/meminfo here")
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"format_version": 1, **params}))
    with pytest.raises(InputError, match=r"needs about 1\d\d\.\d GiB, more than the") as exc:
        load_params(path)
    assert (exc.value.file, exc.value.field, exc.value.value) == (str(path), "n_units", 100000)
    with pytest.raises(ValueError, match=r"n_units=100000: a reservoir of 100000 units"):
        esn.EchoStateNetwork(n_units=100000)
    # the check is against what this machine has: 300 units with 1 MB free is refused too
    monkeypatch.setattr(esn, "available_memory_bytes", lambda: 1_000_000)
    with pytest.raises(ValueError, match=r"more than the 0\.0 GiB"):
        esn.EchoStateNetwork(n_units=300, dtype=np.float32)
    assert esn.EchoStateNetwork(n_units=50).n_units_ == 50  # 50²·0.184·64 B = 29 kB fits


def test_numpy_scalars_are_numbers_and_a_misspelt_key_is_named():
    import numpy as np

    from graspstate.predictor.params import check_params, load_params

    paper = load_params(None)
    p = check_params({**paper, "n_units": np.int64(300), "ridge": np.float32(0.5),
                      "seed": np.uint8(3), "mirror_fingers": np.bool_(False)})
    assert (p["n_units"], p["seed"], p["mirror_fingers"]) == (300, 3, False)
    assert type(p["n_units"]) is int and p["ridge"] == 0.5
    with pytest.raises(InputError, match=r"n_units=np\.True_: must be an integer"):
        check_params({**paper, "n_units": np.bool_(True)})
    # a misspelt optional key was dropped and its default (true) trained instead
    with pytest.raises(InputError, match=r"mirror_finger: unknown key; did you mean "
                                         r"'mirror_fingers'\?"):
        check_params({**paper, "mirror_finger": False})
    assert check_params({**paper, "source": "tune", "rmse": 0.15}) == paper
    assert check_params({**paper, "units": "SI", "seeds": [1, 2]}) == paper  # metadata


def test_a_key_given_twice_is_refused_not_silently_the_last(tmp_path):
    obj = {"format": "graspstate-gsp-params", "format_version": 1, **load_params(None)}
    text = json.dumps(obj).replace('"ridge": 0.0045', '"ridge": 0.0045, "ridge": 0.5')
    (tmp_path / "p.json").write_text(text)
    with pytest.raises(InputError, match=r"ridge: given twice in one JSON object "
                                         r"\(0.0045 and 0.5\); keep one") as err:
        load_params(tmp_path / "p.json")
    assert err.value.file == str(tmp_path / "p.json")
