"""The tuning objective: RMSE of the ordinal readout under the predictability protocol.

Protocol (paper §IV-C-2, for every object at once): the annotated trials of each object that
are not closed-loop runs (the data ``graspstate train`` and ``evaluate gsp`` use), in natural
id order, are split into ``min(4, n)`` contiguous groups; fold k trains the object's readout on
its other groups and tests on group k. Per object and fold:

- features: ``u_t = scaler(raw_step_features(trial))`` with the :class:`FeatureScaler` fitted
  on that object's training trials of the fold only (causal, clipped to [0, 1]);
- reservoir states ``x_t`` of the same ESN for every sequence, from ``x_{-1} = 0``;
- one step ahead: the readout maps ``x_t`` to the *next* step's state ``s_{t+1}``
  (``t = 0 .. K-2``), ordinal target ``y = s`` (``encoding="ordinal"``);
- ridge regression in the dual form (N = 3 trials x 13 steps ≪ n units), intercept free;
- with ``params["mirror_fingers"]`` (the predictor's default) every training trial also
  enters with its fingertips swapped, scaler included, exactly as
  :class:`~graspstate.predictor.gsp.GraspStatePredictor` trains; test trials are the
  recorded ones.

The error of a test step is ``ŷ_t - s_{t+1}`` with ``ŷ`` the raw readout output (the
"waveform" the paper tracks, before rounding); the objective pools every test step of every
object and fold: ``RMSE = sqrt(Σ e² / N_test)``.

Speed: the trial's reservoir is built once and reused by all folds, with W scaled by the
circular-law estimate of its spectral radius (:func:`circular_law_radius`; ``radius="arpack"``
gives the predictor's exact reservoir); in a fold every sequence of every object runs through
it together, ``run_batch`` on a (B, K, 3) tensor (one matrix–matrix product per step), and the
readouts of all the fold's objects are one batched N x N dual solve
(:func:`dual_ridge_predict`). Sequences shorter than the longest (a ramp that stopped
early) are padded at the end; the padding never reaches the real steps because the
reservoir is causal.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from graspstate.data.store import Dataset
from graspstate.data.trial import Trial, is_closed_loop
from graspstate.errors import InputError
from graspstate.features import N_FEATURES, FeatureScaler, raw_step_features, trial_states
from graspstate.predictor.esn import (
    W_DRAW,
    EchoStateNetwork,
    bernoulli,
    connectivity_from_sparsity,
    random_recurrent,
)
from graspstate.predictor.gsp import mirrored
from graspstate.predictor.params import OPTIONAL_PARAMS

N_FOLDS = 4
RADIUS_METHODS = ("circular", "arpack")
# Above this connectivity a dense BLAS product per step beats the sparse one (same result).
DENSE_ABOVE = 0.25


@dataclass(frozen=True)
class LabelledSequence:
    """One trial as the objective sees it: unscaled features (K, 3) and states (K,)."""

    object: str
    trial_id: str
    raw: np.ndarray
    states: np.ndarray
    label_source: str


def labelled_sequences(trials: Sequence[Trial]) -> list[LabelledSequence]:
    """The trials that carry an annotation (human first, else the newest supervisor one),
    closed-loop runs left out (:func:`is_closed_loop`)."""
    out = []
    for t in trials:
        if is_closed_loop(t):
            continue
        ann = t.active_annotation
        if ann is None:
            continue
        states = trial_states(t, ann)
        if states is None or len(states) < 2:
            continue
        out.append(LabelledSequence(t.object, t.trial_id, raw_step_features(t),
                                    np.asarray(states, dtype=np.int64), ann.source))
    return out


@dataclass(frozen=True)
class _SolveGroup:
    """Objects of one fold whose training and test row counts agree, solved as one batch.

    Rows index the fold's states flattened to (B * K_max, n): sequence b, step t -> b K + t.
    """

    train_rows: np.ndarray  # (O, N) int: x_t of the training sequences, t = 0..K-2
    train_y: np.ndarray     # (O, N): s_{t+1}
    test_rows: np.ndarray   # (O, M) int
    test_y: np.ndarray      # (O, M)


@dataclass(frozen=True)
class _FoldData:
    """One fold, ready for the reservoir: inputs (B, K_max, 3) and the batched solves."""

    inputs: np.ndarray               # scaled per object with the fold's own scaler
    groups: tuple[_SolveGroup, ...]


def dual_ridge_predict(X: np.ndarray, y: np.ndarray, Z: np.ndarray, ridge: float) -> np.ndarray:
    """Ridge predictions at Z for O independent problems at once, dual form.

    For each problem (X (N, n), y (N,)) with means x̄, ȳ and Xc = X - 1x̄ᵀ, the readout
    minimising ``‖y - ȳ - Xc w‖² + λ‖w‖²`` (intercept not penalised) predicts::

        ŷ(z) = ȳ + (z - x̄)ᵀ Xcᵀ (Xc Xcᵀ + λ I_N)⁻¹ (y - ȳ)

    (:func:`graspstate.predictor.ridge.ridge_dual` without forming w). X (O, N, n), y (O, N),
    Z (O, M, n) -> (O, M). One batched N x N solve; N ≈ 40 ≪ n.
    """
    x_mean = X.mean(axis=1, keepdims=True)
    y_mean = y.mean(axis=1, keepdims=True)
    xc = X - x_mean
    xct = xc.transpose(0, 2, 1)
    k = xc @ xct
    idx = np.arange(k.shape[1])
    k[:, idx, idx] += ridge
    rhs = (y - y_mean)[..., None]
    try:
        alpha = np.linalg.solve(k, rhs)
    except np.linalg.LinAlgError:  # singular at a tiny ridge: least squares instead
        alpha = np.stack([np.linalg.lstsq(k[o], rhs[o], rcond=None)[0] for o in range(len(k))])
    return ((Z - x_mean) @ xct @ alpha)[..., 0] + y_mean


class PredictabilityObjective:
    """:class:`graspstate.tuning.study.FoldedObjective` for the predictability protocol."""

    def __init__(self, sequences: Sequence[LabelledSequence], n_folds: int = N_FOLDS,
                 radius: str = "circular", dtype: Any = np.float64,
                 closed_loop_runs: Sequence[str] = (), source: str | Path | None = None,
                 all_objects: Sequence[str] = ()) -> None:
        """``source`` (the dataset folder) and ``all_objects`` (every object in it, annotated
        or not) only make the error for data too small to tune on name what it counted."""
        if radius not in RADIUS_METHODS:
            raise ValueError(f"radius must be one of {RADIUS_METHODS}, got {radius!r}")
        self.sequences = list(sequences)
        self.closed_loop_runs_ = list(closed_loop_runs)  # left out, for describe()
        self.radius = radius
        self.dtype = dtype
        by_object: dict[str, list[int]] = {}
        for i, s in enumerate(self.sequences):
            by_object.setdefault(s.object, []).append(i)
        self.objects_ = {o: idx for o, idx in by_object.items() if len(idx) >= 2}
        if not self.objects_:
            counts = {o: 0 for o in all_objects}
            counts.update({o: len(i) for o, i in by_object.items()})
            left_out = len(self.closed_loop_runs_)
            note = (f" ({left_out} closed-loop run{'s' if left_out > 1 else ''} left out)"
                    if left_out else "")
            raise InputError(f"tuning needs an object with at least 2 annotated trials{note}",
                             file=source, field="annotated trials per object", value=counts,
                             has_value=True)
        self.skipped_objects_ = sorted(set(by_object) - set(self.objects_))
        groups = {o: np.array_split(np.asarray(idx), min(n_folds, len(idx)))
                  for o, idx in self.objects_.items()}
        self.n_folds = max(len(g) for g in groups.values())
        self._groups = groups
        self._folds: dict[bool, list[_FoldData]] = {}
        self._esn_key: tuple[Any, ...] | None = None
        self._esn: EchoStateNetwork | None = None

    def folds(self, mirror_fingers: bool) -> list[_FoldData]:
        """Every fold's data, built on first use for each training variant."""
        if mirror_fingers not in self._folds:
            self._folds[mirror_fingers] = [self._fold(self._groups, k, mirror_fingers)
                                           for k in range(self.n_folds)]
        return self._folds[mirror_fingers]

    def _fold(self, groups: dict[str, list[np.ndarray]], k: int,
              mirror_fingers: bool) -> _FoldData:
        rows: list[np.ndarray] = []
        per_object: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        k_max = max(s.raw.shape[0] for s in self.sequences)
        for gs in groups.values():
            if k >= len(gs):
                continue
            test_idx = gs[k]
            train_idx = np.concatenate([g for j, g in enumerate(gs) if j != k])
            train = [(self.sequences[i].raw, self.sequences[i].states) for i in train_idx]
            if mirror_fingers:  # recorded trials first, then their mirrors (as the GSP)
                train += [(mirrored(raw), states) for raw, states in train]
            test = [(self.sequences[i].raw, self.sequences[i].states) for i in test_idx]
            scaler = FeatureScaler().fit(raw for raw, _ in train)
            pairs = []
            for part in (train, test):
                flat, target = [], []
                for raw, states in part:
                    b = len(rows)
                    rows.append(scaler.transform(raw))
                    flat.append(b * k_max + np.arange(raw.shape[0] - 1))
                    target.append(states[1:].astype(np.float64))
                pairs += [np.concatenate(flat), np.concatenate(target)]
            per_object.append((pairs[0], pairs[1], pairs[2], pairs[3]))
        inputs = np.zeros((len(rows), k_max, N_FEATURES))
        for b, r in enumerate(rows):
            inputs[b, :r.shape[0]] = r
            inputs[b, r.shape[0]:] = r[-1]  # padding: after the real steps, never read
        by_shape: dict[tuple[int, int], list[int]] = {}
        for o, (tr, _, te, _) in enumerate(per_object):
            by_shape.setdefault((tr.size, te.size), []).append(o)
        solve_groups = tuple(
            _SolveGroup(*(np.stack([per_object[o][j] for o in members]) for j in range(4)))
            for members in by_shape.values())
        return _FoldData(inputs, solve_groups)

    # ------------------------------------------------------------------ scoring
    def reservoir(self, params: Mapping[str, Any]) -> EchoStateNetwork:
        """The ESN of ``params`` (built once per set and reused by every fold)."""
        key = (*(params[k] for k in ("n_units", "input_scaling", "spectral_radius",
                                     "sparsity", "sparsity_meaning", "leak_rate", "seed")),
               *(params.get(k, OPTIONAL_PARAMS[k])
                 for k in ("input_connectivity", "bias_scaling")))
        if self._esn is None or key != self._esn_key:
            self._esn = build_reservoir(params, self.radius, self.dtype)
            self._esn_key = key
        return self._esn

    def fold_errors(self, params: Mapping[str, Any], fold: int) -> tuple[float, int]:
        """(Σ e², number of test steps) of fold ``fold`` over every object.

        The readout is the ordinal one whatever ``params["encoding"]`` says, as in
        :func:`graspstate.evaluation.gsp.predictability_rmse`; ``params["mirror_fingers"]``
        (default: the predictor's) says whether training trials enter mirrored too.
        """
        mirror = bool(params.get("mirror_fingers", OPTIONAL_PARAMS["mirror_fingers"]))
        data = self.folds(mirror)[fold]
        esn = self.reservoir(params)
        states = esn.run_batch(data.inputs).reshape(-1, esn.n_units_).astype(np.float64)
        sse, count = 0.0, 0
        for g in data.groups:
            pred = dual_ridge_predict(states[g.train_rows], g.train_y, states[g.test_rows],
                                      float(params["ridge"]))
            err = (pred - g.test_y).ravel()
            sse += float(err @ err)
            count += err.size
        return sse, count

    # ---------------------------------------------------------------- reporting
    def fingerprint(self) -> dict[str, Any]:
        """What the study is tuned on: objects, trial ids, a hash of features and labels, and
        how the reservoir's W is drawn from its seed (scores of another draw differ)."""
        h = hashlib.sha256()
        for s in self.sequences:
            h.update(f"{s.object}/{s.trial_id}".encode())
            h.update(np.ascontiguousarray(s.raw, dtype=np.float64).tobytes())
            h.update(np.ascontiguousarray(s.states, dtype=np.int64).tobytes())
        return {"objects": {o: [self.sequences[i].trial_id for i in idx]
                            for o, idx in self.objects_.items()},
                "sha256": h.hexdigest(), "n_folds": self.n_folds, "w_draw": W_DRAW}

    def describe(self) -> str:
        n = sum(len(i) for i in self.objects_.values())
        text = (f"{len(self.objects_)} object(s), {n} annotated trials, "
                f"{self.n_folds}-fold predictability protocol")
        if self.skipped_objects_:
            text += f" (skipped, < 2 annotated trials: {', '.join(self.skipped_objects_)})"
        if self.closed_loop_runs_:
            n_runs = len(self.closed_loop_runs_)
            text += (f" ({n_runs} closed-loop run{'s' if n_runs > 1 else ''} left out, as "
                     "train and evaluate do)")
        return text


def circular_law_radius(w: sp.csr_array) -> float:
    """Cheap estimate of ρ(W) for a random W with i.i.d. entries: ``‖W‖_F / sqrt(n)``.

    By the circular law the eigenvalues of an n x n matrix with i.i.d. zero-mean entries of
    variance σ² fill the disk of radius ``σ sqrt(n)``; with ``nnz`` non-zeros,
    ``σ² n = Σ w_ij² / n``. O(nnz) instead of hundreds of Arnoldi mat-vecs; within about
    1-3 % of the exact radius at n = 300..1000 (benchmarks/bench_tune.py prints the gap).
    """
    n = w.shape[0]
    return float(np.sqrt(np.dot(w.data, w.data) / n))


def build_reservoir(params: Mapping[str, Any], radius: str = "circular",
                    dtype: Any = np.float64) -> EchoStateNetwork:
    """The predictor's ESN for ``params`` (same seed streams, same W, W_in and b draws as
    :meth:`EchoStateNetwork.initialize`), W scaled to ``spectral_radius`` using the exact
    radius (``"arpack"``, what ``EchoStateNetwork`` does) or the circular-law estimate."""
    n = int(params["n_units"])
    c = connectivity_from_sparsity(float(params["sparsity"]), params["sparsity_meaning"])
    input_connectivity = float(params.get("input_connectivity",
                                          OPTIONAL_PARAMS["input_connectivity"]))
    bias_scaling = float(params.get("bias_scaling", OPTIONAL_PARAMS["bias_scaling"]))
    if radius == "arpack":
        return EchoStateNetwork(
            n_units=n, input_scaling=float(params["input_scaling"]),
            spectral_radius=float(params["spectral_radius"]), sparsity=float(params["sparsity"]),
            leak_rate=float(params["leak_rate"]), seed=int(params["seed"]),
            sparsity_meaning=params["sparsity_meaning"], dtype=dtype,
            input_connectivity=input_connectivity, bias_scaling=bias_scaling,
            layout="dense" if c > DENSE_ABOVE else "csr")
    rng_w, rng_in, rng_b = (np.random.default_rng(s) for s in
                            np.random.SeedSequence(int(params["seed"])).spawn(3))
    w = random_recurrent(n, c, rng_w)  # the predictor's own draw, not a copy of it
    rho = circular_law_radius(w)
    if rho > 0:
        w = w * (float(params["spectral_radius"]) / rho)
    w_in = float(params["input_scaling"]) * bernoulli((n, N_FEATURES), input_connectivity,
                                                      rng_in)
    bias = bias_scaling * bernoulli((n,), 1.0, rng_b)
    return EchoStateNetwork.from_matrices(
        w, w_in, bias, float(params["leak_rate"]), dtype=dtype, n_units=n,
        input_scaling=float(params["input_scaling"]),
        spectral_radius=float(params["spectral_radius"]), sparsity=float(params["sparsity"]),
        seed=int(params["seed"]), sparsity_meaning=params["sparsity_meaning"],
        bias_scaling=bias_scaling, input_connectivity=input_connectivity,
        layout="dense" if c > DENSE_ABOVE else "csr")


def build_objective(dataset: str | Path, radius: str = "circular") -> PredictabilityObjective:
    """The objective on every annotated trial of the dataset at ``dataset`` that is not a
    closed-loop run.

    ``radius="arpack"`` gives exactly :func:`graspstate.evaluation.gsp.predictability_rmse`
    (the predictor's own reservoir) when every object has at least 4 annotated trials; the
    default cheap radius is what the search uses.
    """
    trials = list(Dataset(dataset).trials())
    runs = [f"{t.object}/{t.trial_id}" for t in trials if is_closed_loop(t)]
    return PredictabilityObjective(labelled_sequences(trials), radius=radius,
                                   closed_loop_runs=runs, source=dataset,
                                   all_objects=sorted({t.object for t in trials}))
