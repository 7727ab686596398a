"""The tuning objective: RMSE of the ordinal readout under the predictability protocol.

Protocol (paper §IV-C-2, for every object at once): the trials of each object, in natural
id order, are split into ``min(4, n)`` contiguous groups; fold k trains the object's readout on
its other groups and tests on group k. Per object and fold:

- features: ``u_t = scaler(raw_step_features(trial))`` with the :class:`FeatureScaler` fitted
  on that object's training trials of the fold only (causal, clipped to [0, 1]);
- reservoir states ``x_t`` of the same ESN for every sequence, from ``x_{-1} = 0``;
- one step ahead: the readout maps ``x_t`` to the *next* step's state ``s_{t+1}``
  (``t = 0 .. K-2``), ordinal target ``y = s`` (``encoding="ordinal"``);
- ridge regression in the dual form (N = 3 trials x 13 steps ≪ n units), intercept free.

The error of a test step is ``ŷ_t - s_{t+1}`` with ``ŷ`` the raw readout output (the
"waveform" the paper tracks, before rounding); the objective pools every test step of every
object and fold: ``RMSE = sqrt(Σ e² / N_test)``.

Speed: the trial's reservoir is built once and reused by all folds; in a fold every sequence
of every object runs through it together, ``run_batch`` on a (B, K, 3) tensor (one
matrix–matrix product per step), and each object's readout is one N x N dual solve.
Sequences shorter than the longest (a closed-loop trial that stopped early) are padded at the
end; the padding never reaches the real steps because the reservoir is causal.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from graspstate.data.store import Dataset
from graspstate.data.trial import Trial
from graspstate.errors import InputError
from graspstate.features import FeatureScaler, raw_step_features, trial_states
from graspstate.predictor.esn import EchoStateNetwork
from graspstate.predictor.ridge import encode_states, ridge_dual

N_FOLDS = 4


@dataclass(frozen=True)
class LabelledSequence:
    """One trial as the objective sees it: unscaled features (K, 3) and states (K,)."""

    object: str
    trial_id: str
    raw: np.ndarray
    states: np.ndarray
    label_source: str


def labelled_sequences(trials: Sequence[Trial]) -> list[LabelledSequence]:
    """The trials that carry an annotation (human first, else the newest supervisor one)."""
    out = []
    for t in trials:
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
class _FoldData:
    """One fold, ready for the reservoir: inputs (B, K, 3) and, per object, its rows."""

    inputs: np.ndarray            # (B, K_max, 3), scaled per object with the fold's scaler
    lengths: np.ndarray           # (B,)
    train: dict[str, np.ndarray]  # object -> sequence indices (into B) for training
    test: dict[str, np.ndarray]   # object -> sequence indices for testing
    states: list[np.ndarray]      # per sequence, (K,)


class PredictabilityObjective:
    """:class:`graspstate.tuning.study.FoldedObjective` for the predictability protocol."""

    def __init__(self, sequences: Sequence[LabelledSequence], n_folds: int = N_FOLDS,
                 dtype: Any = np.float64) -> None:
        self.sequences = list(sequences)
        self.dtype = dtype
        by_object: dict[str, list[int]] = {}
        for i, s in enumerate(self.sequences):
            by_object.setdefault(s.object, []).append(i)
        self.objects_ = {o: idx for o, idx in by_object.items() if len(idx) >= 2}
        if not self.objects_:
            raise InputError("tuning needs an object with at least 2 annotated trials",
                             field="trials", value={o: len(i) for o, i in by_object.items()})
        self.skipped_objects_ = sorted(set(by_object) - set(self.objects_))
        groups = {o: np.array_split(np.asarray(idx), min(n_folds, len(idx)))
                  for o, idx in self.objects_.items()}
        self.n_folds = max(len(g) for g in groups.values())
        self._folds = [self._fold(groups, k) for k in range(self.n_folds)]
        self._esn_key: tuple[Any, ...] | None = None
        self._esn: EchoStateNetwork | None = None

    def _fold(self, groups: dict[str, list[np.ndarray]], k: int) -> _FoldData:
        rows: list[np.ndarray] = []
        states: list[np.ndarray] = []
        train: dict[str, np.ndarray] = {}
        test: dict[str, np.ndarray] = {}
        for obj, gs in groups.items():
            if k >= len(gs):
                continue
            test_idx = gs[k]
            train_idx = np.concatenate([g for j, g in enumerate(gs) if j != k])
            scaler = FeatureScaler().fit(self.sequences[i].raw for i in train_idx)
            start = len(rows)
            for i in np.concatenate([train_idx, test_idx]):
                rows.append(scaler.transform(self.sequences[i].raw))
                states.append(self.sequences[i].states)
            train[obj] = np.arange(start, start + len(train_idx))
            test[obj] = np.arange(start + len(train_idx), len(rows))
        lengths = np.array([r.shape[0] for r in rows])
        inputs = np.zeros((len(rows), int(lengths.max()), 3))
        for b, r in enumerate(rows):
            inputs[b, :r.shape[0]] = r
            inputs[b, r.shape[0]:] = r[-1]  # hold the last reading (never reaches real steps)
        return _FoldData(inputs, lengths, train, test, states)

    # ------------------------------------------------------------------ scoring
    def reservoir(self, params: Mapping[str, Any]) -> EchoStateNetwork:
        """The ESN of ``params`` (built once per set and reused by every fold)."""
        key = tuple(params[k] for k in ("n_units", "input_scaling", "spectral_radius",
                                        "sparsity", "sparsity_meaning", "leak_rate", "seed"))
        if self._esn is None or key != self._esn_key:
            self._esn = EchoStateNetwork(
                n_units=int(params["n_units"]), input_scaling=float(params["input_scaling"]),
                spectral_radius=float(params["spectral_radius"]),
                sparsity=float(params["sparsity"]), leak_rate=float(params["leak_rate"]),
                seed=int(params["seed"]), sparsity_meaning=params["sparsity_meaning"],
                dtype=self.dtype)
            self._esn_key = key
        return self._esn

    def fold_errors(self, params: Mapping[str, Any], fold: int) -> tuple[float, int]:
        """(Σ e², number of test steps) of fold ``fold`` over every object."""
        if params.get("encoding", "ordinal") != "ordinal":
            raise InputError("the tuning objective is the ordinal readout's RMSE",
                             field="encoding", value=params.get("encoding"))
        data = self._folds[fold]
        states = self.reservoir(params).run_batch(data.inputs).astype(np.float64)
        sse, count = 0.0, 0
        for obj, train_idx in data.train.items():
            x_train, y_train = _one_step_pairs(states, data, train_idx)
            w, c = ridge_dual(x_train, encode_states(y_train, "ordinal"), float(params["ridge"]))
            x_test, y_test = _one_step_pairs(states, data, data.test[obj])
            err = (x_test @ w + c)[:, 0] - y_test
            sse += float(err @ err)
            count += err.size
        return sse, count

    # ---------------------------------------------------------------- reporting
    def fingerprint(self) -> dict[str, Any]:
        """What the study is tuned on: objects, trial ids, and a hash of features and labels."""
        h = hashlib.sha256()
        for s in self.sequences:
            h.update(f"{s.object}/{s.trial_id}".encode())
            h.update(np.ascontiguousarray(s.raw, dtype=np.float64).tobytes())
            h.update(np.ascontiguousarray(s.states, dtype=np.int64).tobytes())
        return {"objects": {o: [self.sequences[i].trial_id for i in idx]
                            for o, idx in self.objects_.items()},
                "sha256": h.hexdigest(), "n_folds": self.n_folds}

    def describe(self) -> str:
        n = sum(len(i) for i in self.objects_.values())
        text = (f"{len(self.objects_)} object(s), {n} annotated trials, "
                f"{self.n_folds}-fold predictability protocol")
        if self.skipped_objects_:
            text += f" (skipped, < 2 annotated trials: {', '.join(self.skipped_objects_)})"
        return text


def _one_step_pairs(states: np.ndarray, data: _FoldData,
                    idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows (x_t, s_{t+1}), t = 0..K-2, of the given sequences, stacked."""
    xs, ys = [], []
    for b in idx:
        k = int(data.lengths[b])
        xs.append(states[b, :k - 1])
        ys.append(data.states[b][1:k])
    return np.vstack(xs), np.concatenate(ys)


def build_objective(dataset: str | Path) -> PredictabilityObjective:
    """The objective on every annotated trial of the dataset at ``dataset``."""
    return PredictabilityObjective(labelled_sequences(list(Dataset(dataset).trials())))
