"""The paper's GSP evaluations (§IV-C1 adaptability, §IV-C2 predictability) as pure functions.

Every split trains on some trials of one object and tests on the others. On a test trial
with states s_0..s_{K−1} the predictor's output at step t is its prediction of s_{t+1}, so a
trial contributes the K − 1 pairs (ŝ_{t+1|t}, s_{t+1}), t = 0..K−2
(:func:`graspstate.predictor.gsp.next_step_pairs`). Accuracy, macro F1 and IoU@Appropriate
(:mod:`graspstate.metrics`) are computed per test trial, averaged over a split's test trials,
then over splits (mean and population standard deviation).

- predictability: k-fold CV per object (k = 4: train on 3, test on 1);
- adaptability: train on every choice of 1, 2, 3 trials, test on the rest.

The baselines of :mod:`graspstate.evaluation.baselines` run on exactly the same splits and
pairs, with the same per-object feature scaler. Labels are each trial's active annotation.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from graspstate.data.trial import Trial
from graspstate.evaluation.baselines import BASELINES
from graspstate.evaluation.folds import Split, combination_splits, kfold_splits
from graspstate.features import FeatureScaler, step_last_indices
from graspstate.metrics import mean, score
from graspstate.predictor.gsp import GraspStatePredictor, labelled_steps
from graspstate.predictor.params import check_params
from graspstate.predictor.ridge import decode_scores

METRICS = ("accuracy", "f1", "iou_appropriate")
METHODS = ("gsp", *BASELINES)
#: Table III of the paper (predictability, 4-fold CV, human labels).
PAPER_PREDICTABILITY: dict[str, dict[str, float]] = {
    obj: {"accuracy": 1.0, "f1": 1.0, "iou_appropriate": 1.0}
    for obj in ("rice_ball", "sandwich", "paper_cup")}


@dataclass(frozen=True)
class LabelledTrial:
    """What the evaluations need from a trial: raw step features, states, force steps."""

    trial_id: str
    raw: np.ndarray     # (K, 3) unscaled [left, right, force_N]
    states: np.ndarray  # (K,)
    force_N: np.ndarray  # (K,) commanded force of each step

    @classmethod
    def from_trial(cls, trial: Trial) -> LabelledTrial:
        raw, states = labelled_steps(trial)
        steps = np.asarray(trial.force_steps_N)[trial.step[step_last_indices(trial.step)]]
        return cls(trial.trial_id, raw, states, steps)


def prepare(trials_by_object: Mapping[str, Sequence[Trial]]) -> dict[str, list[LabelledTrial]]:
    """Features and labels of every trial, computed once (InputError if one is unlabelled)."""
    return {obj: [LabelledTrial.from_trial(t) for t in trials]
            for obj, trials in trials_by_object.items()}


def _as_prepared(data: Mapping[str, Sequence[Any]]) -> dict[str, list[LabelledTrial]]:
    out = {}
    for obj, trials in data.items():
        out[obj] = [t if isinstance(t, LabelledTrial) else LabelledTrial.from_trial(t)
                    for t in trials]
    return out


def label_transitions(trials: Sequence[LabelledTrial]) -> list[dict[str, Any]]:
    """Per trial: first appropriate step, first excessive step, number of appropriate steps.

    A one-step-ahead predictor must announce each transition one step early from u_t alone;
    when these steps differ between an object's trials at similar u_t, a few errors per
    trial are unavoidable, and short appropriate intervals turn one error into a large IoU
    loss (one wrong step of a 3-step interval: IoU 0.5–0.75).
    """
    out = []
    for t in trials:
        grasp = np.flatnonzero(t.states >= 1)
        deform = np.flatnonzero(t.states == 2)
        out.append({"trial_id": t.trial_id,
                    "grasp_step": int(grasp[0]) if grasp.size else None,
                    "deform_step": int(deform[0]) if deform.size else None,
                    "appropriate_steps": int(np.count_nonzero(t.states == 1))})
    return out


def _first_step(states: np.ndarray, at_least: int, offset: int = 0) -> int | None:
    hit = np.flatnonzero(np.asarray(states) >= at_least)
    return int(hit[0]) + offset if hit.size else None


def boundary_check(test: LabelledTrial, predicted_next: np.ndarray,
                   train: Sequence[LabelledTrial]) -> dict[str, Any]:
    """Where a held-out trial's two transitions are and where the GSP put them.

    Steps are numbered as in :func:`label_transitions` (0 = the first force step); the
    prediction ``predicted_next[t]`` is the state announced for step ``t + 1``;
    ``predicted_*_step`` is None when no step was announced that state (never predicted).
    ``*_in_training`` says whether some training trial has its transition at the same step:
    a transition at a step no training trial shows must be inferred from u_t alone, and
    that is where one-step misses concentrate.
    """
    out: dict[str, Any] = {"trial_id": test.trial_id}
    for name, level in (("grasp", 1), ("deform", 2)):
        truth = _first_step(test.states, level)
        seen = {_first_step(t.states, level) for t in train}
        out[f"{name}_step"] = truth
        out[f"predicted_{name}_step"] = _first_step(predicted_next, level, offset=1)
        out[f"{name}_step_in_training"] = truth in seen
    return out


def boundary_summary(splits: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, int]]:
    """Over an object's splits, per transition (``grasp``, ``deform``): ``trials`` (held-out
    trials that have it), ``missed`` (placed at another step), ``unseen`` (at a step no
    training trial of the split has it) and ``missed_unseen`` (both)."""
    out = {}
    for name in ("grasp", "deform"):
        checks = [b for split in splits for b in split.get("boundaries", ())
                  if b[f"{name}_step"] is not None]
        missed = [b for b in checks if b[f"predicted_{name}_step"] != b[f"{name}_step"]]
        unseen = [b for b in checks if not b[f"{name}_step_in_training"]]
        out[name] = {"trials": len(checks), "missed": len(missed), "unseen": len(unseen),
                     "missed_unseen": sum(not b[f"{name}_step_in_training"] for b in missed)}
    return out


def _predictor(params: Mapping[str, Any], dtype: Any) -> GraspStatePredictor:
    return GraspStatePredictor.from_params(dict(params), dtype=dtype)


def _pairs_u(scaler: FeatureScaler, trials: Sequence[LabelledTrial]
             ) -> tuple[np.ndarray, np.ndarray]:
    U = np.vstack([scaler.transform(t.raw)[:-1] for t in trials])
    y = np.concatenate([t.states[1:] for t in trials])
    return U, y


def split_predictions(gsp: GraspStatePredictor, obj: str, train: Sequence[LabelledTrial],
                      test: Sequence[LabelledTrial], baselines: bool = True
                      ) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """Per method, per test trial: (truth s_1..s_{K−1}, predicted next states)."""
    gsp.fit_features(obj, [t.raw for t in train], [t.states for t in train],
                     [t.trial_id for t in train])
    out: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {
        "gsp": [(t.states[1:], decode_scores(gsp.scores_from_features(obj, t.raw),
                                             gsp.encoding)[:-1]) for t in test]}
    if baselines:
        scaler = gsp.scaler(obj)
        U, y = _pairs_u(scaler, train)
        for name, cls in BASELINES.items():
            model = cls().fit(U, y)
            out[name] = [(t.states[1:], model.predict(scaler.transform(t.raw)[:-1]))
                         for t in test]
    return out


def _mean_scores(pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> dict[str, float]:
    per_trial = [score(truth, pred) for truth, pred in pairs]
    return {m: mean(s[m] for s in per_trial) for m in METRICS}


def _summary(split_scores: Sequence[dict[str, float]]) -> dict[str, Any]:
    arr = {m: np.array([s[m] for s in split_scores]) for m in METRICS}
    out: dict[str, Any] = {m: mean(arr[m]) for m in METRICS}
    out["std"] = {m: float(arr[m].std()) for m in METRICS}
    out["min"] = {m: float(arr[m].min()) for m in METRICS}
    out["n_splits"] = len(split_scores)
    return out


def _run_splits(gsp: GraspStatePredictor, obj: str, trials: list[LabelledTrial],
                splits: Sequence[Split], baselines: bool) -> dict[str, Any]:
    per_method: dict[str, list[dict[str, float]]] = {m: [] for m in METHODS}
    records = []
    for train_idx, test_idx in splits:
        train = [trials[i] for i in train_idx]
        test = [trials[i] for i in test_idx]
        preds = split_predictions(gsp, obj, train, test, baselines)
        record: dict[str, Any] = {"train": [t.trial_id for t in train],
                                  "test": [t.trial_id for t in test]}
        for method, pairs in preds.items():
            s = _mean_scores(pairs)
            per_method[method].append(s)
            if method == "gsp":
                record.update(s)
                record["boundaries"] = [boundary_check(t, pred, train)
                                        for t, (_, pred) in zip(test, pairs, strict=True)]
            else:
                record.setdefault("baselines", {})[method] = s
        records.append(record)
    out = _summary(per_method["gsp"])
    if baselines:
        out["baselines"] = {m: _summary(per_method[m]) for m in BASELINES}
    out["splits"] = records
    return out


def predictability(trials_by_object: Mapping[str, Sequence[Any]], params: Mapping[str, Any],
                   *, n_folds: int = 4, dtype: Any = np.float32, baselines: bool = True
                   ) -> dict[str, Any]:
    """Per object, k-fold CV: mean (and spread) of the three metrics over folds.

    Returns ``{"protocol", "n_folds", "params", "per_object": {obj: {"accuracy", "f1",
    "iou_appropriate", "std", "min", "n_splits", "n_trials", "paper", "baselines",
    "splits", "transitions", "boundary_misses"}}, "all_objects": {...}}``
    (``boundary_misses``: see :func:`boundary_summary`; ``transitions``: see
    :func:`label_transitions`; each split's ``boundaries``: see :func:`boundary_check`).
    """
    checked = check_params(dict(params))
    data = _as_prepared(trials_by_object)
    gsp = _predictor(checked, dtype)
    per_object = {}
    for obj, trials in data.items():
        res = _run_splits(gsp, obj, trials, kfold_splits(len(trials), n_folds), baselines)
        res["n_trials"] = len(trials)
        res["paper"] = PAPER_PREDICTABILITY.get(obj)
        res["transitions"] = label_transitions(trials)
        res["boundary_misses"] = boundary_summary(res["splits"])
        per_object[obj] = res
    return {"protocol": "predictability", "n_folds": n_folds, "params": checked,
            "dtype": np.dtype(dtype).name, "per_object": per_object,
            "all_objects": _across_objects(per_object, baselines)}


def _across_objects(per_object: Mapping[str, Mapping[str, Any]], baselines: bool
                    ) -> dict[str, Any]:
    if not per_object:
        return {}
    out: dict[str, Any] = {m: mean(r[m] for r in per_object.values()) for m in METRICS}
    if baselines:
        out["baselines"] = {b: {m: mean(r["baselines"][b][m] for r in per_object.values())
                                for m in METRICS} for b in BASELINES}
    return out


def adaptability(trials_by_object: Mapping[str, Sequence[Any]], params: Mapping[str, Any],
                 *, n_train: Sequence[int] = (1, 2, 3), dtype: Any = np.float32,
                 baselines: bool = True, max_splits: int | None = None
                 ) -> dict[str, Any]:
    """Per object and training-set size n: every n-subset trains, the rest test.

    Returns ``{"protocol", "params", "per_object": {obj: {"1": {...}, "2": {...},
    "3": {...}}}, "holds_or_improves": {obj: bool}}``; each ``{...}`` has the three metrics
    (means over splits), ``std``, ``min``, ``n_splits``, ``baselines`` and ``splits``.
    "Holds or improves" means the mean accuracy and IoU@Appropriate with the largest n are
    at least those with the smallest n.
    """
    checked = check_params(dict(params))
    data = _as_prepared(trials_by_object)
    gsp = _predictor(checked, dtype)
    per_object: dict[str, dict[str, Any]] = {}
    holds: dict[str, bool] = {}
    for obj, trials in data.items():
        sizes = [n for n in n_train if n < len(trials)]
        per_object[obj] = {str(n): _run_splits(gsp, obj, trials,
                                               combination_splits(len(trials), n, max_splits),
                                               baselines) for n in sizes}
        if sizes:
            first, last = per_object[obj][str(sizes[0])], per_object[obj][str(sizes[-1])]
            holds[obj] = all(last[m] >= first[m] - 1e-12 for m in ("accuracy",
                                                                   "iou_appropriate"))
    return {"protocol": "adaptability", "params": checked, "dtype": np.dtype(dtype).name,
            "n_train": [int(n) for n in n_train], "per_object": per_object,
            "holds_or_improves": holds}


def predictability_rmse(trials_by_object: Mapping[str, Sequence[Any]],
                        params: Mapping[str, Any], *, n_folds: int = 4,
                        dtype: Any = np.float32) -> float:
    """The tuning objective: RMSE of the *ordinal* readout output ŷ_t against s_{t+1}
    over every test pair of the predictability protocol, all objects pooled.

    ``sqrt(mean((ŷ_t − s_{t+1})²))``; the readout is trained with the ordinal encoding
    whatever ``params`` says (the paper's objective), with or without mirrored fingers as
    ``params`` says (what :mod:`graspstate.tuning.objective` computes). Pass
    :func:`prepare`'s output to skip feature extraction when calling this many times.
    """
    checked = dict(check_params(dict(params)), encoding="ordinal")
    data = _as_prepared(trials_by_object)
    gsp = _predictor(checked, dtype)
    sq_sum, count = 0.0, 0
    for obj, trials in data.items():
        for train_idx, test_idx in kfold_splits(len(trials), n_folds):
            train = [trials[i] for i in train_idx]
            gsp.fit_features(obj, [t.raw for t in train], [t.states for t in train])
            for i in test_idx:
                y_hat = gsp.scores_from_features(obj, trials[i].raw)[:-1, 0]
                err = y_hat - trials[i].states[1:]
                sq_sum += float(err @ err)
                count += err.size
    if count == 0:
        raise ValueError("no test pairs")
    return float(np.sqrt(sq_sum / count))


# ---------------------------------------------------------------- figure
def adaptability_curves(trials_by_object: Mapping[str, Sequence[Any]],
                        params: Mapping[str, Any], *, n_small: int = 1, n_large: int = 3,
                        dtype: Any = np.float32) -> dict[str, dict[str, Any]]:
    """For the figure: per object, the last trial's truth and the predictions after training
    on its first ``n_small`` and first ``n_large`` trials (fewer if the object has fewer)."""
    checked = check_params(dict(params))
    data = _as_prepared(trials_by_object)
    gsp = _predictor(checked, dtype)
    out = {}
    for obj, trials in data.items():
        if len(trials) < 2:
            continue
        test = trials[-1]
        curves: dict[str, Any] = {"test_trial": test.trial_id,
                                  "force_N": test.force_N[1:].tolist(),
                                  "truth": test.states[1:].tolist(), "predicted": {}}
        for n in sorted({min(n_small, len(trials) - 1), min(n_large, len(trials) - 1)}):
            train = trials[:n]
            pred = split_predictions(gsp, obj, train, [test], baselines=False)["gsp"][0][1]
            curves["predicted"][str(n)] = pred.tolist()
        out[obj] = curves
    return out


def plot_adaptability(curves: Mapping[str, Mapping[str, Any]], path: str | Path) -> Path:
    """PNG in the style of the paper's Fig. (GT solid blue, prediction dashed orange)."""

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from graspstate.data.atomic import atomic_write_png
    from graspstate.states import STATE_NAMES

    objs = list(curves)
    n_cols = max((len(c["predicted"]) for c in curves.values()), default=1)
    fig, axes = plt.subplots(max(len(objs), 1), n_cols, figsize=(4.2 * n_cols,
                                                                  2.3 * max(len(objs), 1)),
                             squeeze=False, sharey=True)
    for r, obj in enumerate(objs):
        c = curves[obj]
        for col, (n, pred) in enumerate(c["predicted"].items()):
            ax = axes[r][col]
            ax.plot(c["force_N"], c["truth"], "-", color="tab:blue", lw=2, label="GT")
            ax.plot(c["force_N"], pred, "--", color="tab:orange", lw=2, label="GSP")
            ax.set_yticks(range(3), STATE_NAMES)
            ax.set_title(f"{obj} ({c['test_trial']}): trained on {n}", fontsize=9)
            ax.set_xlabel("grasping force step [N]")
            ax.grid(alpha=0.3)
            if r == 0 and col == 0:
                ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    out = atomic_write_png(path, fig, dpi=120)
    plt.close(fig)
    return out
