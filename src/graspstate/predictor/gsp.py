"""The Grasp State Predictor: one shared reservoir, one readout (and scaler) per object.

For a trial with scaled sensor vectors u_0..u_{K−1} (K force steps, see
:mod:`graspstate.features`) the reservoir gives states x_0..x_{K−1}; the readout output at
step t, ``ŷ_t = Wᵀ x_t + c``, is the prediction of the grasp state of the **next** step,
t + 1 (paper §III-C, "one-step-ahead"). Training pairs are therefore ``(x_t, s_{t+1})`` for
t = 0..K−2; the last step's state x_{K−1} has no next label inside the trial and is not a
training sample, but its prediction (is the step after the ramp's last one excessive?) is
still returned by :meth:`GraspStatePredictor.predict`. Scoring a prediction against the
labels therefore compares ``predict(trial)[:-1]`` with ``states[1:]``
(:func:`next_step_pairs`).

Scaling: each object has its own :class:`~graspstate.features.FeatureScaler` fitted on the
raw features of that object's training trials (min–max to [0, 1], clipped at prediction
time). :meth:`~GraspStatePredictor.partial_fit` keeps the scaler by default, so only the new
trial runs through the reservoir and its states join the readout's sufficient statistics
(equal to a batch fit on all trials with that scaler); with ``refit_scaler=True`` the scaler
is refitted and, if its bounds move, every stored trial is re-run (equal to a plain batch
:meth:`~GraspStatePredictor.fit`).

Mirrored fingers (``mirror_fingers=True``, the default; ``False`` trains exactly as the
paper): the two fingers of a parallel gripper are alike, so a trial with its left and right
fingertip features swapped, ``(u_R, u_L, f)``, is a trial of the same object with the same
labels, placed the other way round. Each readout (and scaler) is then fitted on every trial
and its mirror: the training set doubles without another human label, and an object placed
so that the usually later finger touches first is no longer outside what the readout has
seen. The stored trials are the recorded ones; the mirrors are made when fitting. It is the
default because of what it measured on the simulated rig (docs/control.md): without it a
closed-loop grasp whose first finger no training trial shared nearly always failed. Turn it
off for a gripper whose two fingers differ (one fixed jaw, different pads or sensors).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from graspstate.data.trial import Trial, check_name
from graspstate.errors import InputError
from graspstate.features import (
    FEATURE_NAMES,
    N_FEATURES,
    FeatureScaler,
    first_contact_finger,
    raw_step_features,
    step_times,
    trial_states,
)
from graspstate.ladder import merge_ladders, same_ladder
from graspstate.predictor import kernels
from graspstate.predictor.esn import EchoStateNetwork
from graspstate.predictor.params import GSP_KEYS, check_params
from graspstate.predictor.ridge import RidgeReadout, decode_scores

DTYPES = {"float64": np.float64, "float32": np.float32}


def next_step_pairs(predicted: np.ndarray, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(truth, prediction) aligned for scoring: ``states[1:]`` against ``predicted[:-1]``."""
    return np.asarray(states)[1:], np.asarray(predicted)[:-1]


def mirrored(raw: np.ndarray) -> np.ndarray:
    """Step features (K, 3) with the fingers swapped: ``(u_R, u_L, f)`` for ``(u_L, u_R, f)``."""
    return np.asarray(raw)[:, [1, 0, 2]]


def labelled_steps(trial: Trial) -> tuple[np.ndarray, np.ndarray]:
    """Raw step features (K, 3) and per-step states (K,) from the active annotation."""
    states = trial_states(trial)
    if states is None:
        raise InputError("trial has no annotation to train on (annotate it or run the "
                         "supervisor first)", file=f"{trial.object}/{trial.trial_id}",
                         field="annotations")
    raw = raw_step_features(trial)
    if raw.shape[0] < 2:
        raise InputError("needs at least 2 force steps for one-step-ahead training",
                         file=f"{trial.object}/{trial.trial_id}", field="step",
                         value=raw.shape[0])
    check_finite_features(raw, f"{trial.object}/{trial.trial_id}")
    return raw, states


def check_finite_features(raw: np.ndarray, where: str) -> None:
    """An :class:`InputError` naming the first step and feature that is not finite: one NaN
    taxel made the scaler's bounds NaN, which zeroed that column for every trial."""
    bad = np.argwhere(~np.isfinite(raw))
    if bad.size:
        k, j = (int(v) for v in bad[0])
        raise InputError(f"feature is not finite at step {k}", file=where,
                         field=FEATURE_NAMES[j], value=float(raw[k, j]))


def _check_new_trial(obj: str, ids: Sequence[str], raws: Sequence[np.ndarray], tid: str,
                     raw: np.ndarray) -> None:
    """The same trial (same id and the same step features) as one of ``ids``/``raws``, e.g. a
    notebook cell run again, is an :class:`InputError`; two trials that only share an id (from
    two datasets) are two trials."""
    if any(t == tid and np.array_equal(r, raw) for t, r in zip(ids, raws, strict=True)):
        raise InputError(f"this trial is already in the readout of {obj!r} (each trial "
                         "counts once)", field="trial_id", value=tid)


def step_duration_s(trial: Trial) -> float | None:
    """How long the trial's force steps lasted: the median time between the steps' last
    samples (None for a trial of one step)."""
    ends = step_times(trial)
    return float(np.median(np.diff(ends))) if ends.size >= 2 else None


@dataclass
class ObjectReadout:
    """Everything the predictor keeps for one object; ``ladders``: the distinct force ladders
    (``Trial.force_steps_N``) of its training trials, in order, and ``step_durations``: how
    long their force steps lasted (:func:`step_duration_s`; empty: not known, e.g. a readout
    fitted from features alone or saved before they were kept)."""

    scaler: FeatureScaler
    readout: RidgeReadout
    raw: list[np.ndarray] = field(default_factory=list)
    states: list[np.ndarray] = field(default_factory=list)
    trial_ids: list[str] = field(default_factory=list)
    ladders: list[tuple[float, ...]] = field(default_factory=list)
    step_durations: list[float] = field(default_factory=list)

    def add_ladder(self, force_steps_N: Sequence[float]) -> None:
        ladder = tuple(float(f) for f in force_steps_N)
        if not any(same_ladder(ladder, x) for x in self.ladders):
            self.ladders.append(ladder)


def _check_shared_esn(esn: EchoStateNetwork, gsp: GraspStatePredictor) -> None:
    """A reservoir passed in must be the one the predictor's hyperparameters describe: they
    are what ``save`` writes and ``load`` rebuilds it from."""
    mine = {"n_units": gsp.n_units, "input_scaling": gsp.input_scaling,
            "spectral_radius": gsp.spectral_radius, "sparsity": gsp.sparsity,
            "sparsity_meaning": gsp.sparsity_meaning, "leak_rate": gsp.leak_rate,
            "seed": gsp.seed, "bias_scaling": gsp.bias_scaling,
            "input_connectivity": gsp.input_connectivity}
    theirs = {**esn.hyperparameters(), "n_units": esn.n_units_}
    diff = [f"{k}: predictor {mine[k]!r}, reservoir {theirs[k]!r}" for k in mine
            if mine[k] != theirs[k]]
    if np.dtype(gsp.dtype) != np.dtype(esn.compute_dtype):
        diff.append(f"dtype: predictor {np.dtype(gsp.dtype).name}, reservoir "
                    f"{np.dtype(esn.compute_dtype).name}")
    if diff:
        raise ValueError("esn does not match the predictor's hyperparameters ("
                         + "; ".join(diff) + ")")


class GraspStatePredictor:
    """ESN + per-object ridge readouts; the paper's hyperparameters are the defaults.

    Hyperparameters: those of :class:`EchoStateNetwork` and :class:`RidgeReadout`, plus
    ``dtype`` (compute precision; float32 by default: ``benchmarks/bench_predictor.py``
    checks that it predicts the same classes as float64 on every evaluation split, with
    states within 1e-5), ``mirror_fingers`` (see the module doc), and the reservoir's
    ``input_connectivity`` and ``bias_scaling`` (passed to :class:`EchoStateNetwork`; not in
    the paper). Learned state:
    ``esn_``, ``active_object_`` and one :class:`ObjectReadout` per object (``objects()``,
    ``readout(obj)``, ``scaler(obj)``).
    """

    def __init__(self, n_units: int = 628, input_scaling: float = 0.671,
                 spectral_radius: float = 0.366, sparsity: float = 0.816,
                 sparsity_meaning: str = "fraction_zero", leak_rate: float = 0.808,
                 ridge: float = 0.0045, encoding: str = "ordinal", seed: int = 0,
                 mirror_fingers: bool = True, input_connectivity: float = 1.0,
                 bias_scaling: float = 1.0, dtype: Any = np.float32,
                 esn: EchoStateNetwork | None = None) -> None:
        self.n_units = n_units
        self.input_scaling = input_scaling
        self.spectral_radius = spectral_radius
        self.sparsity = sparsity
        self.sparsity_meaning = sparsity_meaning
        self.leak_rate = leak_rate
        self.ridge = ridge
        self.encoding = encoding
        self.seed = seed
        self.mirror_fingers = mirror_fingers
        self.input_connectivity = input_connectivity
        self.bias_scaling = bias_scaling
        self.dtype = dtype
        if encoding not in ("ordinal", "onehot"):
            raise ValueError(f"encoding must be 'ordinal' or 'onehot', got {encoding!r}")
        if esn is not None:
            _check_shared_esn(esn, self)
        self.esn_ = esn if esn is not None else EchoStateNetwork(
            n_units=n_units, input_scaling=input_scaling, spectral_radius=spectral_radius,
            sparsity=sparsity, leak_rate=leak_rate, seed=seed,
            sparsity_meaning=sparsity_meaning, dtype=dtype,  # type: ignore[arg-type]
            input_connectivity=input_connectivity, bias_scaling=bias_scaling)
        self._objects: dict[str, ObjectReadout] = {}
        self.active_object_: str | None = None
        self._active: ObjectReadout | None = None
        self._x = self.esn_.zero_state()
        self._pre = np.empty_like(self._x)
        self._n_out = 1 if encoding == "ordinal" else 3
        self._scores = np.empty(self._n_out)
        self._warm = False

    @classmethod
    def from_params(cls, params: dict[str, Any], dtype: Any = np.float32
                    ) -> GraspStatePredictor:
        """A predictor from a hyperparameter dict (:func:`~graspstate.predictor.params.
        load_params`)."""
        p = check_params(params)
        return cls(**{k: p[k] for k in GSP_KEYS}, dtype=dtype)

    def params(self) -> dict[str, Any]:
        """The hyperparameters in the parameter-file format (``GSP_KEYS``)."""
        return {"n_units": int(self.n_units), "input_scaling": float(self.input_scaling),
                "spectral_radius": float(self.spectral_radius),
                "sparsity": float(self.sparsity), "sparsity_meaning": self.sparsity_meaning,
                "leak_rate": float(self.leak_rate), "ridge": float(self.ridge),
                "encoding": self.encoding, "seed": int(self.seed),
                "mirror_fingers": bool(self.mirror_fingers),
                "input_connectivity": float(self.input_connectivity),
                "bias_scaling": float(self.bias_scaling)}

    # ----------------------------------------------------------- registry
    def objects(self) -> list[str]:
        return list(self._objects)

    def _entry(self, obj: str) -> ObjectReadout:
        try:
            return self._objects[obj]
        except KeyError:
            raise InputError(f"no readout for this object (known: {self.objects()})",
                             field="object", value=obj) from None

    def scaler(self, obj: str) -> FeatureScaler:
        """The object's feature scaler: the controller builds u_t with it."""
        return self._entry(obj).scaler

    def readout(self, obj: str) -> RidgeReadout:
        return self._entry(obj).readout

    def trial_ids(self, obj: str) -> list[str]:
        return list(self._entry(obj).trial_ids)

    def training_ladder(self, obj: str) -> tuple[float, ...] | None:
        """The force ladder the object's readout was trained on: the longest of its training
        trials' ladders (the others being that one stopped below the top), None when not
        known. An :class:`InputError` when two training trials had different ladders: each
        prediction is for the next step of the ladder trained on, so a controller needs one.
        """
        ladders = self._entry(obj).ladders  # an unknown object is its own error
        try:
            return merge_ladders(ladders)
        except ValueError as exc:
            raise InputError(f"the readout was trained on trials with different force "
                             f"ladders ({exc}); retrain it on trials of one ladder",
                             field="object", value=obj) from None

    def training_step_duration(self, obj: str) -> float | None:
        """The median duration of the force steps of the object's training trials (s),
        None when not known: the settled reading of a step depends on how long it is held
        (creep), so the controller should hold its steps about as long."""
        durations = self._entry(obj).step_durations
        return float(np.median(durations)) if durations else None

    def training_step_durations(self, obj: str) -> list[float]:
        """The step duration (s) of each of the object's training trials whose is known."""
        return list(self._entry(obj).step_durations)

    def training_first_contact(self, obj: str) -> dict[str, int]:
        """How many of the object's training trials touched ``left``, ``right`` or ``both``
        first (:func:`~graspstate.features.first_contact_finger`); with mirrored fingers each
        trial's mirror counts too. A grasp whose first finger has count 0 is outside what
        the readout has seen."""
        counts = {"left": 0, "right": 0, "both": 0}
        swap = {"left": "right", "right": "left", "both": "both"}
        for raw in self._entry(obj).raw:
            finger = first_contact_finger(raw)
            if finger is None:
                continue
            counts[finger] += 1
            if self.mirror_fingers:
                counts[swap[finger]] += 1
        return counts

    def use(self, obj: str) -> GraspStatePredictor:
        """Switch the streaming readout to ``obj`` (a dictionary look-up) and reset.

        The first call also compiles the streaming kernels (see
        :meth:`EchoStateNetwork.warmup`), so that :meth:`step` is fast from the first step.
        """
        self._active = self._entry(obj)
        self.active_object_ = obj
        if not self._warm:
            self.esn_.warmup()
            kernels.readout(self._active.readout.coef_, self._active.readout.intercept_,
                            self._x, self._scores)
            self._warm = True
        return self.reset()

    # ----------------------------------------------------------- training
    def fit(self, obj: str, trials: Sequence[Trial], scaler: FeatureScaler | None = None
            ) -> GraspStatePredictor:
        """Fit ``obj``'s scaler and readout on ``trials`` (replacing any earlier fit).

        ``scaler``: use these bounds instead of fitting them on ``trials``.
        """
        check_name(obj, None, "object")
        if len(trials) == 0:
            raise InputError("needs at least one trial", field="object", value=obj)
        pairs = [labelled_steps(t) for t in trials]
        return self.fit_features(
            obj, [r for r, _ in pairs], [s for _, s in pairs], [t.trial_id for t in trials],
            scaler=scaler, ladders=[t.force_steps_N for t in trials],
            step_durations=[d for d in map(step_duration_s, trials) if d is not None])

    def fit_features(self, obj: str, raws: Sequence[np.ndarray], states: Sequence[np.ndarray],
                     trial_ids: Sequence[str] | None = None,
                     scaler: FeatureScaler | None = None,
                     ladders: Sequence[Sequence[float]] = (),
                     step_durations: Sequence[float] = ()) -> GraspStatePredictor:
        """:meth:`fit` from precomputed raw step features (K, 3) and states (K,) per trial;
        ``ladders`` and ``step_durations``: the trials' force ladders and step durations, if
        known (:meth:`training_ladder`, :meth:`training_step_duration`)."""
        if len(raws) == 0 or len(raws) != len(states):
            raise ValueError("needs as many state sequences as feature sequences, at least 1")
        for r, s in zip(raws, states, strict=True):
            if r.ndim != 2 or r.shape[1] != 3 or r.shape[0] != s.shape[0] or r.shape[0] < 2:
                raise ValueError(f"features (K, 3) with K >= 2 and K states, got {r.shape} "
                                 f"and {s.shape}")
        for i, (r, s_) in enumerate(zip(raws, states, strict=True)):
            check_finite_features(np.asarray(r, dtype=np.float64), f"{obj} trial #{i}")
            if not np.isin(np.asarray(s_), (0, 1, 2)).all():
                raise InputError("states must be 0 (sliding), 1 (appropriate) or 2 "
                                 "(excessive)", file=f"{obj} trial #{i}", field="states",
                                 value=np.asarray(s_).tolist())
        ids = list(trial_ids) if trial_ids is not None else [f"#{i}" for i in range(len(raws))]
        for i, (tid, raw) in enumerate(zip(ids, raws, strict=True)):
            _check_new_trial(obj, ids[:i], raws[:i], tid, raw)
        entry = ObjectReadout(scaler if scaler is not None else FeatureScaler(),
                              RidgeReadout(self.ridge, self.encoding),
                              [np.asarray(r, dtype=np.float64) for r in raws],
                              [np.asarray(s, dtype=np.int64) for s in states], ids)
        for ladder in ladders:
            entry.add_ladder(ladder)
        entry.step_durations = [float(d) for d in step_durations]
        self._refit(entry, refit_scaler=scaler is None)
        self._install(obj, entry)
        return self

    def partial_fit(self, obj: str, trial: Trial, refit_scaler: bool = False
                    ) -> GraspStatePredictor:
        """Add one trial to ``obj`` (creating it) and re-solve the readout.

        ``refit_scaler=False`` (default, the online path): the object's scaler keeps the bounds
        it was fitted with (a new object's come from this first trial; later trials are
        clipped into them); only the new trial runs through the reservoir and its states are
        added to the readout's sufficient statistics. The result equals
        ``fit(obj, all_trials, scaler=self.scaler(obj))``.

        ``refit_scaler=True``: the scaler is refitted on all the object's trials; if its
        bounds move every stored trial is re-run. The result equals ``fit(obj, all_trials)``.
        """
        check_name(obj, None, "object")
        raw, states = labelled_steps(trial)
        entry = self._objects.get(obj)
        if entry is None:
            entry = ObjectReadout(FeatureScaler().fit(self._with_mirrors([raw])),
                                  RidgeReadout(self.ridge, self.encoding))
        # only the new trial (an older model may hold a trial twice itself)
        _check_new_trial(obj, entry.trial_ids, entry.raw, trial.trial_id, raw)
        old_scaler = entry.scaler
        old_low, old_high = entry.scaler.low_, entry.scaler.high_
        lengths = (len(entry.ladders), len(entry.step_durations), len(entry.raw))
        if entry.ladders or not entry.trial_ids:  # unknown ladders stay unknown
            entry.add_ladder(trial.force_steps_N)
        duration = step_duration_s(trial)
        if duration is not None and (entry.step_durations or not entry.trial_ids):
            entry.step_durations.append(duration)
        entry.raw.append(raw)
        entry.states.append(states)
        entry.trial_ids.append(trial.trial_id)
        try:
            if refit_scaler:
                entry.scaler = FeatureScaler().fit(self._with_mirrors(entry.raw))
            same_bounds = (old_low is not None and np.array_equal(old_low, entry.scaler.low_)
                           and np.array_equal(old_high, entry.scaler.high_))
            if same_bounds and getattr(entry.readout, "solver_", None) in ("dual", "primal"):
                xs = self._states_many(entry.scaler, self._with_mirrors([raw]))
                entry.readout.partial_fit(np.vstack([x[:-1] for x in xs]),
                                          np.concatenate([states[1:]] * len(xs)))
            else:
                self._refit(entry, refit_scaler=refit_scaler)
        except BaseException:  # the readout keeps the trials it was solved on
            del entry.ladders[lengths[0]:], entry.step_durations[lengths[1]:]
            del entry.raw[lengths[2]:], entry.states[lengths[2]:], entry.trial_ids[lengths[2]:]
            entry.scaler = old_scaler
            raise
        self._install(obj, entry)
        return self

    def _install(self, obj: str, entry: ObjectReadout) -> None:
        self._objects[obj] = entry
        if self.active_object_ == obj:
            self._active = entry

    def _with_mirrors(self, raws: list[np.ndarray]) -> list[np.ndarray]:
        """``raws`` and, with ``mirror_fingers``, their mirrors after them (labels repeat)."""
        return [*raws, *map(mirrored, raws)] if self.mirror_fingers else list(raws)

    def _refit(self, entry: ObjectReadout, refit_scaler: bool = True) -> None:
        raws = self._with_mirrors(entry.raw)
        if refit_scaler or entry.scaler.low_ is None:
            entry.scaler = FeatureScaler().fit(raws)
        xs = self._states_many(entry.scaler, raws)
        X = np.vstack([x[:-1] for x in xs])
        y = np.concatenate([s[1:] for s in entry.states] * (len(xs) // len(entry.states)))
        entry.readout = RidgeReadout(self.ridge, self.encoding).fit(X, y)

    def _states_for(self, scaler: FeatureScaler, raw: np.ndarray) -> np.ndarray:
        return self.esn_.run(scaler.transform(raw)).astype(np.float64, copy=False)

    def _states_many(self, scaler: FeatureScaler, raws: list[np.ndarray]) -> list[np.ndarray]:
        # the trial kernel (not run_batch), so training states are bit for bit the ones
        # predict and step see; run_pair takes two sequences per pass over W (a trial and
        # its mirror), with the same result as two runs
        out: list[np.ndarray] = []
        for i in range(0, len(raws) - 1, 2):
            pair = self.esn_.run_pair(scaler.transform(raws[i]), scaler.transform(raws[i + 1]))
            out.extend(x.astype(np.float64, copy=False) for x in pair)
        if len(raws) % 2:
            out.append(self._states_for(scaler, raws[-1]))
        return out

    # --------------------------------------------------------- prediction
    def _resolve(self, trial: Trial, obj: str | None) -> tuple[str, ObjectReadout]:
        name = obj if obj is not None else (
            trial.object if trial.object in self._objects else self.active_object_)
        if name is None:
            raise InputError(f"no readout for this object (known: {self.objects()}); "
                             "pass object= or call use()", field="object", value=trial.object)
        return name, self._entry(name)

    def predict_scores(self, trial: Trial, obj: str | None = None) -> np.ndarray:
        """Readout outputs (K, m); row t predicts step t + 1 (m = 1 ordinal, 3 onehot)."""
        _, entry = self._resolve(trial, obj)
        return self.scores_from_features(entry, raw_step_features(trial))

    def scores_from_features(self, entry: ObjectReadout | str, raw: np.ndarray) -> np.ndarray:
        """Readout outputs (K, m) for raw step features (K, 3) under an object's readout."""
        e = self._entry(entry) if isinstance(entry, str) else entry
        return e.readout.decision_function(self._states_for(e.scaler, raw))

    def predict(self, trial: Trial, obj: str | None = None) -> np.ndarray:
        """Predicted next-step states (K,): entry t is the state predicted for step t + 1.

        The readout used is ``obj``'s, else the trial's object's, else the active one.
        """
        return decode_scores(self.predict_scores(trial, obj), self.encoding)

    # ---------------------------------------------------------- streaming
    def reset(self) -> GraspStatePredictor:
        """Start a new grasp: reservoir state back to 0."""
        self._x[:] = 0
        return self

    def step(self, u_t: np.ndarray) -> tuple[int, np.ndarray]:
        """Feed one scaled sensor vector u_t (3,); returns (state of step t + 1, outputs).

        Outputs are the raw readout values (1 for ordinal, 3 for onehot), a fresh array.
        u_t must be finite and in [0, 1], as :meth:`FeatureScaler.transform` (``scaler(obj)``)
        returns it: anything else (NaN, raw counts) raises ValueError and leaves the reservoir
        state as it was.
        """
        entry = self._active
        if entry is None:
            raise RuntimeError("no active object: call use(object) first")
        if type(u_t) is not np.ndarray:  # a list or tuple (the kernels need an array)
            u_t = np.asarray(u_t, dtype=np.float64)
        values = (u_t.tolist() if u_t.ndim == 1
                  else u_t.ravel().tolist())  # tolist: ~0.2 µs on the hot path
        if len(values) != N_FEATURES:
            raise ValueError(f"u_t must have {N_FEATURES} values (left, right, force), got "
                             f"{len(values)}")
        for v in values:
            if not 0.0 <= v <= 1.0:  # NaN too
                # NaN would stay in the state until reset (float32: ZeroDivisionError), and
                # raw features would drive the reservoir far from what the readout was fit on
                what = "finite" if all(map(math.isfinite, values)) else "not finite"
                raise ValueError("u_t must be scaled features in [0, 1] "
                                 f"(scaler(obj).transform), got {values} ({what})")
        self.esn_.step(u_t, self._x, self._pre)
        kernels.readout(entry.readout.coef_, entry.readout.intercept_, self._x, self._scores)
        s = self._scores
        state = (int(min(max(np.rint(s[0]), 0.0), 2.0)) if self._n_out == 1
                 else int(np.argmax(s)))
        return state, s.copy()

    @property
    def state_(self) -> np.ndarray:
        """A copy of the current reservoir state x_t."""
        return self._x.copy()

    # -------------------------------------------------------- persistence
    def save(self, path: Any) -> None:
        """Write ``path/gsp.json`` and ``path/gsp.npz`` (see :mod:`graspstate.predictor.io`)."""
        from graspstate.predictor.io import save_predictor

        save_predictor(self, path)

    @classmethod
    def load(cls, path: Any, dtype: Any = None) -> GraspStatePredictor:
        """A saved predictor (:func:`~graspstate.predictor.io.load_predictor`); ``dtype``
        (np.float32 or np.float64) overrides the saved compute precision."""
        from graspstate.predictor.io import load_predictor

        return load_predictor(path, dtype=dtype)

    # used by io
    def _entries(self) -> dict[str, ObjectReadout]:
        return self._objects
