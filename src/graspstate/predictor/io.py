"""Saving and loading a :class:`GraspStatePredictor`: a folder with JSON + NPZ, no pickle.

::

    MODEL/
      gsp.json   {"format": "graspstate-gsp-model", "format_version": 1,
                  "package_version", "params": {hyperparameters}, "esn": {dtype, layout,
                  bias_scaling, input_connectivity}, "active_object",
                  "objects": [{"name", "scaler": {low, high, names}, "trial_ids",
                               "n_samples_seen", "force_steps_N": [[ladder], ...],
                               "step_duration_s": [per trial]}],
                  "npz_sha256"}
      gsp.npz    W_data, W_indices, W_indptr (CSR, float64), W_in, bias, and per object i:
                 obj<i>_coef, obj<i>_intercept, obj<i>_raw (ΣK × 3 raw step features),
                 obj<i>_lengths (K per trial), obj<i>_states (ΣK)

``force_steps_N`` holds the distinct force ladders of the object's training trials (the
controller ramps that ladder) and ``step_duration_s`` how long each one's force steps lasted
(the robot controller holds its steps as long); both are absent in a model saved before they
were kept (not known). The
matrices are stored, not re-drawn from the seed, so a model loads identically on any
NumPy. The training features and labels are kept so that ``partial_fit`` can continue after
loading. ``gsp.npz`` is written first and ``gsp.json`` last (both atomically), and
``gsp.json`` holds the SHA-256 of the ``gsp.npz`` it was saved with (``npz_sha256``): a re-save
stopped between the two writes, or an edited ``gsp.npz``, is refused on loading with an error
naming the file, never loaded as a mix of two saves. (A model saved before the checksum
existed loads without the check.) The ``esn`` block repeats the reservoir settings of
``params``; an edit that makes them disagree, or names an ``active_object`` the model does
not have, is refused naming the field.
"""

from __future__ import annotations

import hashlib
import io
import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from graspstate import __version__
from graspstate.data.atomic import atomic_write_bytes, atomic_write_json
from graspstate.data.jsontext import RepeatedKeyError, loads_unique_keys
from graspstate.data.npz import read_npz
from graspstate.errors import FormatVersionError, InputError
from graspstate.features import N_FEATURES, FeatureScaler
from graspstate.predictor import simd
from graspstate.predictor.esn import LAYOUTS, EchoStateNetwork
from graspstate.predictor.gsp import DTYPES, GraspStatePredictor, ObjectReadout
from graspstate.predictor.params import GSP_KEYS, PRE_KEY_DEFAULTS, check_params
from graspstate.predictor.ridge import RidgeReadout
from graspstate.states import N_STATES

MODEL_FORMAT = "graspstate-gsp-model"
MODEL_FORMAT_VERSION = 1
JSON_NAME = "gsp.json"
NPZ_NAME = "gsp.npz"


def save_predictor(model: GraspStatePredictor, path: str | Path) -> None:
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise InputError("model path exists and is not a folder", file=folder)
    folder.mkdir(parents=True, exist_ok=True)
    esn = model.esn_
    w = esn.W_
    arrays: dict[str, np.ndarray] = {"W_data": w.data, "W_indices": w.indices.astype(np.int32),
                                     "W_indptr": w.indptr.astype(np.int64),
                                     "W_in": esn.W_in_, "bias": esn.bias_}
    objects = []
    for i, (name, entry) in enumerate(model._entries().items()):
        ro = entry.readout
        arrays[f"obj{i}_coef"] = ro.coef_
        arrays[f"obj{i}_intercept"] = ro.intercept_
        arrays[f"obj{i}_raw"] = np.vstack(entry.raw) if entry.raw else np.zeros((0, 3))
        arrays[f"obj{i}_lengths"] = np.array([r.shape[0] for r in entry.raw], dtype=np.int64)
        arrays[f"obj{i}_states"] = (np.concatenate(entry.states) if entry.states
                                    else np.zeros(0, dtype=np.int64))
        objects.append({"name": name, "scaler": entry.scaler.to_json(),
                        "trial_ids": list(entry.trial_ids),
                        "n_samples_seen": int(ro.n_samples_seen_),
                        "force_steps_N": [list(x) for x in entry.ladders],
                        "step_duration_s": list(entry.step_durations)})
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    npz_bytes = buf.getvalue()
    atomic_write_bytes(folder / NPZ_NAME, npz_bytes)
    dtype_name = np.dtype(model.dtype).name
    atomic_write_json(folder / JSON_NAME, {
        "format": MODEL_FORMAT, "format_version": MODEL_FORMAT_VERSION,
        "package_version": __version__, "params": model.params(),
        "esn": {"dtype": dtype_name, "layout": esn.layout,
                "bias_scaling": float(esn.bias_scaling),
                "input_connectivity": float(esn.input_connectivity)},
        "active_object": model.active_object_, "objects": objects,
        "npz_sha256": hashlib.sha256(npz_bytes).hexdigest()})


def load_predictor(path: str | Path, dtype: Any = None) -> GraspStatePredictor:
    """Load a saved predictor; ``dtype`` overrides the saved compute precision."""
    folder = Path(path)
    meta_path = folder / JSON_NAME
    if not meta_path.is_file():
        raise InputError(f"not a GSP model folder (no {JSON_NAME})", file=folder)
    try:
        meta = loads_unique_keys(meta_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON ({exc.msg})", file=meta_path) from None
    except RepeatedKeyError as exc:
        raise InputError(str(exc), file=meta_path, field=exc.key) from None
    except UnicodeDecodeError:
        raise InputError("not UTF-8 text", file=meta_path) from None
    if not isinstance(meta, dict) or meta.get("format") != MODEL_FORMAT:
        raise InputError(f"not a GSP model (expected format {MODEL_FORMAT!r})", file=meta_path,
                         field="format", value=meta.get("format") if isinstance(meta, dict)
                         else None)
    version = meta.get("format_version")
    if version != MODEL_FORMAT_VERSION:
        raise FormatVersionError(
            f"{meta_path}: format_version={version!r}: this graspstate {__version__} reads GSP "
            f"models of format_version {MODEL_FORMAT_VERSION} (written by graspstate "
            f"{meta.get('package_version', '?')}); retrain with 'graspstate train'")
    for key, kind, name in (("params", dict, "an object"), ("esn", dict, "an object"),
                            ("objects", list, "an array")):
        if not isinstance(meta.get(key, kind()), kind):
            raise InputError(f"must be {name}", file=meta_path, field=key)
    # a model saved before an optional key existed was trained with that key's old behaviour
    params = check_params({**PRE_KEY_DEFAULTS, **meta.get("params", {})}, file=meta_path)
    esn_meta = meta.get("esn", {})
    dt_name = np.dtype(dtype).name if dtype is not None else esn_meta.get("dtype", "float64")
    if dt_name not in DTYPES:
        raise InputError(f"must be one of {sorted(DTYPES)}", file=meta_path, field="esn.dtype",
                         value=dt_name)
    layout = _esn_layout(meta_path, esn_meta, params, dt_name)
    npz_path = folder / NPZ_NAME
    if not npz_path.is_file():
        raise InputError("missing file", file=npz_path)
    # read once: the arrays loaded are the bytes the checksum is checked on (a save
    # replacing gsp.npz between two reads could otherwise pair one file's arrays with the
    # other's check)
    npz_bytes = npz_path.read_bytes()
    arrays = read_npz(npz_path, data=npz_bytes)
    _check_npz_checksum(meta_path, npz_path, meta, npz_bytes)
    n = params["n_units"]
    _check_reservoir_arrays(npz_path, arrays, n)
    try:
        w = sp.csr_array((arrays["W_data"], arrays["W_indices"], arrays["W_indptr"]),
                         shape=(n, n))
        esn = EchoStateNetwork.from_matrices(
            w, arrays["W_in"], arrays["bias"], params["leak_rate"], dtype=DTYPES[dt_name],
            layout=layout,
            input_scaling=params["input_scaling"], spectral_radius=params["spectral_radius"],
            sparsity=params["sparsity"], seed=params["seed"],
            sparsity_meaning=params["sparsity_meaning"],
            bias_scaling=params["bias_scaling"],
            input_connectivity=params["input_connectivity"])
    except (KeyError, ValueError) as exc:
        raise InputError(f"inconsistent reservoir arrays ({exc})", file=npz_path) from None
    model = GraspStatePredictor(**{k: params[k] for k in GSP_KEYS}, dtype=DTYPES[dt_name],
                                esn=esn)
    n_out = 1 if params["encoding"] == "ordinal" else N_STATES
    for i, obj in enumerate(meta.get("objects", [])):
        if not isinstance(obj, dict) or not isinstance(obj.get("name"), str):
            raise InputError("must be an object with a \"name\" string", file=meta_path,
                             field=f"objects[{i}]")
        if obj["name"] in model.objects():
            raise InputError("names an object twice", file=meta_path,
                             field=f"objects[{i}].name", value=obj["name"])
        _check_object_meta(meta_path, obj, i)
        try:
            _check_object_arrays(npz_path, arrays, i, n, n_out)
            lengths = arrays[f"obj{i}_lengths"]
            bounds = np.cumsum(lengths)[:-1]
            raw = np.split(arrays[f"obj{i}_raw"], bounds)
            states = np.split(arrays[f"obj{i}_states"].astype(np.int64), bounds)
            if len(lengths) != len(obj["trial_ids"]):
                raise InputError(f"{len(lengths)} trial lengths for "
                                 f"{len(obj['trial_ids'])} trial ids", file=npz_path,
                                 field=f"obj{i}_lengths", value=lengths.tolist())
            back = [j for j, s_ in enumerate(states) if np.any(np.diff(s_) < 0)]
            if back:  # a trial's states never go back (sliding, appropriate, excessive)
                raise InputError(f"trial {obj['trial_ids'][back[0]]!r} would have states "
                                 "that go back: the lengths do not split the arrays into "
                                 "the saved trials", file=npz_path, field=f"obj{i}_lengths",
                                 value=lengths.tolist())
            readout = RidgeReadout(params["ridge"], params["encoding"]).set_solution(
                arrays[f"obj{i}_coef"], arrays[f"obj{i}_intercept"], obj["n_samples_seen"])
            entry = ObjectReadout(FeatureScaler.from_json(obj["scaler"]), readout,
                                  list(raw), list(states), list(obj["trial_ids"]),
                                  [tuple(map(float, x)) for x in obj.get("force_steps_N", [])],
                                  [float(d) for d in obj.get("step_duration_s", [])])
        except InputError:
            raise
        except KeyError as exc:
            raise InputError("missing array or field", file=npz_path, field=str(exc)) from None
        except ValueError as exc:  # the scaler's bounds in the JSON
            raise InputError(f"bad scaler ({exc})", file=meta_path,
                             field=f"objects[{i}].scaler") from None
        model._entries()[obj["name"]] = entry
    active = meta.get("active_object")
    if active is not None:
        if not isinstance(active, str) or active not in model.objects():
            raise InputError(f"must be null or one of the model's objects {model.objects()}",
                             file=meta_path, field="active_object", value=active,
                             has_value=True)
        model.use(active)
    return model


def _esn_layout(path: Path, esn_meta: dict[str, Any], params: dict[str, Any],
                dt_name: str) -> str:
    """The saved compute layout (checked), and the ``esn`` block's copies of the reservoir
    settings, which must be those of ``params`` (the reservoir is built from the latter)."""
    for key in ("bias_scaling", "input_connectivity"):
        if key not in esn_meta:
            continue
        value = esn_meta[key]
        if (isinstance(value, bool) or not isinstance(value, int | float)
                or float(value) != params[key]):
            raise InputError(f"must equal params.{key} ({params[key]!r})", file=path,
                             field=f"esn.{key}", value=value, has_value=True)
    layout = esn_meta.get("layout", "auto")
    if layout not in LAYOUTS:
        raise InputError(f"must be one of {list(LAYOUTS)}", file=path, field="esn.layout",
                         value=layout, has_value=True)
    if layout == "perm" and not (dt_name == "float32" and simd.available()):
        layout = "auto"  # a compute choice, not part of the model: this host cannot run it
    return layout


def _check_npz_checksum(meta_path: Path, npz_path: Path, meta: dict[str, Any],
                        npz_bytes: bytes) -> None:
    expected = meta.get("npz_sha256")
    if expected is None:  # saved before the checksum existed
        return
    if not isinstance(expected, str):
        raise InputError("must be a hex string", file=meta_path, field="npz_sha256",
                         value=expected, has_value=True)
    if hashlib.sha256(npz_bytes).hexdigest() != expected:
        raise InputError(f"not the arrays this {JSON_NAME} was saved with (its SHA-256 "
                         f"differs from {JSON_NAME}'s npz_sha256: edited, or from another "
                         "save that stopped before writing its gsp.json); save the model "
                         "again", file=npz_path)


def _check_reservoir_arrays(path: Path, arrays: dict[str, np.ndarray], n: int) -> None:
    """W (CSR), W_in and b: shapes, index ranges and finite values (the kernels read W's
    column indices unchecked, so one out of range reads outside the state vector)."""
    for name in ("W_data", "W_indices", "W_indptr", "W_in", "bias"):
        if name not in arrays:
            raise InputError("missing array", file=path, field=name)

    def need(name: str, ok: bool, expected: str) -> None:
        if not ok:
            raise InputError(f"has shape {arrays[name].shape} and dtype {arrays[name].dtype}, "
                             f"expected {expected}", file=path, field=name)

    data, indices, indptr = arrays["W_data"], arrays["W_indices"], arrays["W_indptr"]
    need("W_data", data.ndim == 1 and data.dtype.kind == "f", "a 1-D float array")
    need("W_indices", indices.shape == data.shape and indices.dtype.kind in "iu",
         f"{data.shape} integers")
    need("W_indptr", indptr.shape == (n + 1,) and indptr.dtype.kind in "iu",
         f"({n + 1},) integers")
    if indptr[0] != 0 or indptr[-1] != data.size or np.any(np.diff(indptr) < 0):
        raise InputError(f"must rise from 0 to {data.size} (the number of non-zeros of W)",
                         file=path, field="W_indptr")
    if indices.size and (indices.min() < 0 or indices.max() >= n):
        raise InputError(f"column indices must be in 0..{n - 1}", file=path, field="W_indices")
    need("W_in", arrays["W_in"].shape == (n, N_FEATURES) and arrays["W_in"].dtype.kind == "f",
         f"({n}, {N_FEATURES}) floats")
    need("bias", arrays["bias"].shape == (n,) and arrays["bias"].dtype.kind == "f",
         f"({n},) floats")
    for name in ("W_data", "W_in", "bias"):
        if not np.all(np.isfinite(arrays[name])):
            raise InputError("holds non-finite values", file=path, field=name)


def _check_object_meta(path: Path, obj: dict[str, Any], i: int) -> None:
    """Types of one object's JSON entry (its arrays are checked by _check_object_arrays)."""
    seen = obj.get("n_samples_seen")
    if isinstance(seen, bool) or not isinstance(seen, int) or seen < 0:
        raise InputError("must be an integer >= 0", file=path,
                         field=f"objects[{i}].n_samples_seen", value=seen, has_value=True)
    ids = obj.get("trial_ids")
    if not isinstance(ids, list) or not all(isinstance(t, str) for t in ids):
        raise InputError("must be an array of strings", file=path,
                         field=f"objects[{i}].trial_ids")
    scaler = obj.get("scaler")
    if not isinstance(scaler, dict) or "low" not in scaler or "high" not in scaler:
        raise InputError("must be an object with \"low\" and \"high\"", file=path,
                         field=f"objects[{i}].scaler")
    ladders = obj.get("force_steps_N", [])  # absent: saved before the ladders were kept
    if not isinstance(ladders, list):
        raise InputError("must be an array of force ladders", file=path,
                         field=f"objects[{i}].force_steps_N")
    for j, ladder in enumerate(ladders):
        if not (isinstance(ladder, list) and ladder
                and all(isinstance(f, int | float) and not isinstance(f, bool)
                        and math.isfinite(f) and f > 0 for f in ladder)
                and all(b > a for a, b in itertools.pairwise(ladder))):
            raise InputError("must be a non-empty array of positive, strictly increasing "
                             "forces (N)", file=path, field=f"objects[{i}].force_steps_N[{j}]",
                             value=ladder, has_value=True)
    durations = obj.get("step_duration_s", [])  # absent: saved before they were kept
    if not (isinstance(durations, list)
            and all(isinstance(d, int | float) and not isinstance(d, bool)
                    and math.isfinite(d) and d > 0 for d in durations)):
        raise InputError("must be an array of step durations (s, > 0)", file=path,
                         field=f"objects[{i}].step_duration_s", value=durations,
                         has_value=True)


def _check_object_arrays(path: Path, arrays: dict[str, np.ndarray], i: int, n_units: int,
                         n_out: int) -> None:
    """Shapes of one object's saved arrays (the streaming kernels do not bounds-check)."""
    def need(name: str, ok: bool, expected: str) -> None:
        if not ok:
            raise InputError(f"has shape {arrays[name].shape}, expected {expected}", file=path,
                             field=name)

    coef, icpt = arrays[f"obj{i}_coef"], arrays[f"obj{i}_intercept"]
    need(f"obj{i}_coef", coef.shape == (n_units, n_out), f"({n_units}, {n_out})")
    need(f"obj{i}_intercept", icpt.shape == (n_out,), f"({n_out},)")
    raw, states, lengths = (arrays[f"obj{i}_raw"], arrays[f"obj{i}_states"],
                            arrays[f"obj{i}_lengths"])
    need(f"obj{i}_raw", raw.ndim == 2 and raw.shape[1] == N_FEATURES, f"(N, {N_FEATURES})")
    need(f"obj{i}_lengths", lengths.ndim == 1 and lengths.dtype.kind in "iu"
         and bool(np.all(lengths >= 0)) and int(lengths.sum()) == raw.shape[0],
         f"per-trial step counts summing to {raw.shape[0]} (the rows of obj{i}_raw)")
    need(f"obj{i}_states", states.shape == (raw.shape[0],)
         and bool(np.all((states >= 0) & (states < N_STATES))),
         f"({raw.shape[0]},) with states 0..{N_STATES - 1}")
    for name in (f"obj{i}_coef", f"obj{i}_intercept", f"obj{i}_raw"):
        if not np.all(np.isfinite(arrays[name])):
            raise InputError("holds non-finite values", file=path, field=name)
