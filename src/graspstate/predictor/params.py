"""The GSP hyperparameter file: JSON with a format version, the paper's Table II by default.

::

    {"format": "graspstate-gsp-params", "format_version": 1,
     "n_units": 628, "input_scaling": 0.671, "spectral_radius": 0.366, "sparsity": 0.816,
     "sparsity_meaning": "fraction_zero", "leak_rate": 0.808, "ridge": 0.0045,
     "encoding": "ordinal", "seed": 0}

``sparsity_meaning`` says how ``sparsity`` is read (see :mod:`graspstate.predictor.esn`):
``"fraction_zero"`` (W has ``1 − sparsity`` non-zeros) or ``"connectivity"`` (W has
``sparsity`` non-zeros). Optional:

- ``"mirror_fingers"`` (default ``true``; ``false`` is the paper's training exactly): also
  train every readout on each trial with its left and right fingertips swapped (see
  :mod:`graspstate.predictor.gsp` for why and what it measured);
- ``"input_connectivity"`` (default 1.0: every unit sees every input) and ``"bias_scaling"``
  (default 1.0: a ±1 bias per unit), the two reservoir settings the paper does not list (see
  :mod:`graspstate.predictor.esn`). ReservoirPy 0.4's ``Reservoir`` defaults are 0.1 and no
  bias (``0``).

Extra keys (e.g. ``"source"``, an Optuna study's ``"trial"``) are ignored, except one that
looks like a misspelt key (``"mirror_finger"``), which is an error naming the key it
resembles.
"""

from __future__ import annotations

import difflib
import json
import math
import numbers
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from graspstate.data.atomic import atomic_write_json
from graspstate.data.jsontext import RepeatedKeyError, loads_unique_keys
from graspstate.errors import FormatVersionError, InputError
from graspstate.predictor.esn import reservoir_too_large

PARAMS_FORMAT = "graspstate-gsp-params"
PARAMS_FORMAT_VERSION = 1
PARAM_KEYS = ("n_units", "input_scaling", "spectral_radius", "sparsity", "sparsity_meaning",
              "leak_rate", "ridge", "encoding", "seed")
OPTIONAL_PARAMS: dict[str, Any] = {"mirror_fingers": True, "input_connectivity": 1.0,
                                   "bias_scaling": 1.0}
# What a saved model or a tuning study made before an optional key existed did: such a model
# was trained (and such a study scored) without mirrored fingers.
PRE_KEY_DEFAULTS: dict[str, Any] = {"mirror_fingers": False, "input_connectivity": 1.0,
                                    "bias_scaling": 1.0}
GSP_KEYS = PARAM_KEYS + tuple(OPTIONAL_PARAMS)


def paper_params_path() -> Path:
    """The packaged file with the paper's hyperparameters."""
    return Path(str(resources.files("graspstate") / "resources" / "params_paper.json"))


def load_params(path: str | Path | None = None) -> dict[str, Any]:
    """Read and check a hyperparameter file (None: the paper's); returns ``GSP_KEYS``."""
    file = paper_params_path() if path is None else Path(path)
    try:
        obj = loads_unique_keys(file.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("no such file", file=file) from None
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON ({exc.msg}, line {exc.lineno})", file=file) from None
    except RepeatedKeyError as exc:
        raise InputError(str(exc), file=file, field=exc.key) from None
    if not isinstance(obj, dict):
        raise InputError("must be a JSON object", file=file)
    if obj.get("format", PARAMS_FORMAT) != PARAMS_FORMAT:
        raise InputError(f"not a GSP parameter file (expected {PARAMS_FORMAT!r})", file=file,
                         field="format", value=obj.get("format"))
    version = obj.get("format_version")
    if version != PARAMS_FORMAT_VERSION:
        raise FormatVersionError(f"{file}: format_version={version!r}: this graspstate reads "
                                 f"parameter files of format_version {PARAMS_FORMAT_VERSION}")
    return check_params(obj, file=file)


def check_params(obj: dict[str, Any], *, file: str | Path | None = None) -> dict[str, Any]:
    """The 9 required hyperparameters and the optional ones (``OPTIONAL_PARAMS``, defaults
    filled in) from ``obj``, type- and range-checked (InputError otherwise)."""
    for key in obj:  # a misspelt optional key would be dropped and its default used
        if key not in GSP_KEYS:
            # 0.9: "mirror_finger" (0.96) is caught, metadata such as "units" (0.83 against
            # "n_units") or "seeds" (0.89) is not
            near = difflib.get_close_matches(str(key), GSP_KEYS, n=1, cutoff=0.9)
            if near:
                raise InputError(f"unknown key; did you mean {near[0]!r}?", file=file,
                                 field=str(key))
    for key in PARAM_KEYS:
        if key not in obj:
            raise InputError("missing key", file=file, field=key)
    out: dict[str, Any] = {}
    out["n_units"] = _int(obj, "n_units", file, low=1)
    out["seed"] = _int(obj, "seed", file, low=0)
    for key, low, high, low_open in (("input_scaling", 0.0, None, False),
                                     ("spectral_radius", 0.0, None, False),
                                     ("sparsity", 0.0, 1.0, False),
                                     ("leak_rate", 0.0, 1.0, True),
                                     ("ridge", 0.0, None, False)):
        out[key] = _float(obj, key, file, low, high, low_open)
    for key, allowed in (("sparsity_meaning", ("fraction_zero", "connectivity")),
                         ("encoding", ("ordinal", "onehot"))):
        if obj[key] not in allowed:
            raise InputError(f"must be one of {list(allowed)}", file=file, field=key,
                             value=obj[key], has_value=True)
        out[key] = obj[key]
    mirror = obj.get("mirror_fingers", OPTIONAL_PARAMS["mirror_fingers"])
    if not isinstance(mirror, bool | np.bool_):
        raise InputError("must be true or false", file=file, field="mirror_fingers",
                         value=mirror, has_value=True)
    out["mirror_fingers"] = bool(mirror)
    with_defaults = {**OPTIONAL_PARAMS, **obj}
    out["input_connectivity"] = _float(with_defaults, "input_connectivity", file, 0.0, 1.0,
                                       True)
    out["bias_scaling"] = _float(with_defaults, "bias_scaling", file, 0.0, None, False)
    c = 1.0 - out["sparsity"] if out["sparsity_meaning"] == "fraction_zero" else out["sparsity"]
    if c <= 0.0:
        raise InputError("leaves W without connections", file=file, field="sparsity",
                         value=out["sparsity"])
    too_large = reservoir_too_large(out["n_units"], c)
    if too_large is not None:
        raise InputError(too_large, file=file, field="n_units", value=out["n_units"])
    return out


def save_params(path: str | Path, params: dict[str, Any], **extra: Any) -> None:
    """Write ``params`` (checked) atomically with the format header; ``extra`` keys added."""
    checked = check_params(params, file=path)
    atomic_write_json(path, {"format": PARAMS_FORMAT, "format_version": PARAMS_FORMAT_VERSION,
                             **extra, **checked})


def _int(obj: dict[str, Any], key: str, file: Any, low: int) -> int:
    v = obj[key]  # NumPy integers and whole floats count; booleans do not
    if isinstance(v, bool | np.bool_) or not (
            isinstance(v, numbers.Integral)
            or (isinstance(v, numbers.Real) and math.isfinite(v) and float(v).is_integer())):
        raise InputError("must be an integer", file=file, field=key, value=v, has_value=True)
    if int(v) < low:
        raise InputError(f"must be >= {low}", file=file, field=key, value=v)
    return int(v)


def _float(obj: dict[str, Any], key: str, file: Any, low: float, high: float | None,
           low_open: bool) -> float:
    v = obj[key]  # NumPy scalars count; booleans do not
    if isinstance(v, bool | np.bool_) or not isinstance(v, numbers.Real):
        raise InputError("must be a number", file=file, field=key, value=v, has_value=True)
    try:
        as_float = float(v)
    except OverflowError:  # an integer beyond float range
        as_float = math.inf
    if not math.isfinite(as_float):  # json reads Infinity, NaN and 1e400 as floats
        raise InputError("must be a finite number", file=file, field=key, value=v,
                         has_value=True)
    v = as_float
    if v < low or (low_open and v == low) or (high is not None and v > high):
        rng = f"{'(' if low_open else '['}{low}, {high if high is not None else 'inf'}"
        rng += "]" if high is not None else ")"
        raise InputError(f"must be in {rng}", file=file, field=key, value=v)
    return v
