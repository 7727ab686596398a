"""The paper's Supervisor Generator evaluation (§IV-B, Table I).

Per object, its human-annotated trials (natural id order; closed-loop runs left out) are
split into ``n_folds`` contiguous folds (:func:`graspstate.evaluation.folds.kfold_splits`,
the GSP evaluation's split; 4 in the paper, fewer if the object has fewer trials). For each
fold ``f`` and each ``k`` in ``shots``, the k references are the first trial of each of the folds
``f+1, f+2, ...`` (cyclically, so they always come from other folds), and the targets are all
the object's trials that are not references (``n - k`` of them, as in the paper's 12 / 9 / 6
over three objects of four trials). Every target's predicted times become per-step states
(``labels_from_times`` at the step times), compared with the states from its human times.
Accuracy and macro F1 are computed over all steps of all targets of all folds of the object
pooled. A target whose labelling failed counts as wrong on every step (and is listed): for
accuracy it matches nothing, for F1 each of its steps is given the class ``(truth + 1) mod 3``.
The result's ``targets`` counts the labels asked for (one per target per fold and k),
``failures`` lists the failed ones and ``failure_reasons`` counts them by reason, most
frequent first. A k given twice in ``shots`` is an :class:`InputError`.
The human annotation of a target is never shown to the supervisor.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from graspstate import metrics
from graspstate.data.store import Dataset
from graspstate.data.trial import Trial, is_closed_loop
from graspstate.errors import InputError
from graspstate.evaluation.folds import kfold_splits
from graspstate.features import labels_from_times, step_times, trial_states
from graspstate.metrics import accuracy, failed_as_wrong, macro_f1
from graspstate.supervisor.backends.base import Backend
from graspstate.supervisor.cache import ResponseCache, cache_key
from graspstate.supervisor.prompt import LabelRequest, Reference, prompt_versions
from graspstate.supervisor.runner import DEFAULT_MAX_ATTEMPTS, Labeller, Outcome, video_ref
from graspstate.video import ensure_composites

DEFAULT_FOLDS = 4
#: Table I of the paper (Gemini 3 Pro), accuracy and F1 per object and number of examples.
PAPER_TABLE: dict[str, dict[str, dict[str, float]]] = {
    "rice_ball": {"0": {"accuracy": 0.74, "f1": 0.64}, "1": {"accuracy": 0.94, "f1": 0.92},
                  "2": {"accuracy": 1.00, "f1": 1.00}},
    "sandwich": {"0": {"accuracy": 0.84, "f1": 0.71}, "1": {"accuracy": 1.00, "f1": 1.00},
                 "2": {"accuracy": 1.00, "f1": 1.00}},
    "paper_cup": {"0": {"accuracy": 0.72, "f1": 0.67}, "1": {"accuracy": 0.97, "f1": 0.95},
                  "2": {"accuracy": 0.97, "f1": 0.94}},
}


def fold_plan(trial_ids: Sequence[str], k: int, n_folds: int = DEFAULT_FOLDS
              ) -> list[tuple[list[str], list[str]]]:
    """[(references, targets)] per fold, as in the module docstring."""
    n = len(trial_ids)
    if k < 0:
        raise InputError("must be >= 0", field="shots", value=k)
    if n_folds < 1:
        raise InputError("must be >= 1", field="folds", value=n_folds)
    if k >= n:
        raise InputError(f"needs more than {k} annotated trials per object, has {n}",
                         field="shots", value=k)
    n_used = min(n_folds, n)
    if n_used >= 2:
        folds = [[trial_ids[i] for i in test] for _, test in kfold_splits(n, n_used)]
    else:
        folds = [list(trial_ids)]
    if k > len(folds) - 1:
        raise InputError(f"{k} references need {k + 1} folds, the object gives {len(folds)}",
                         field="shots", value=k)
    plan = []
    for f in range(len(folds)):
        refs = [folds[(f + j) % len(folds)][0] for j in range(1, k + 1)]
        plan.append((refs, [t for t in trial_ids if t not in refs]))
    return plan


@dataclass(frozen=True)
class _Job:
    obj: str
    k: int
    fold: int
    target: str
    request: LabelRequest


def repeated_k(shots: Sequence[int]) -> int | None:
    """The first number of references given twice in ``shots``, or None."""
    for i, k in enumerate(shots):
        if k in shots[:i]:
            return k
    return None


def evaluate_sg(dataset: Dataset, backend: Backend, *, shots: Sequence[int] = (0, 1, 2),
                objects: Sequence[str] | None = None, n_folds: int = DEFAULT_FOLDS,
                concurrency: int = 1, use_cache: bool = True,
                max_attempts: int = DEFAULT_MAX_ATTEMPTS,
                advance: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run the protocol; returns ``{"per_object": {obj: {"k": {"accuracy", "f1", ...}}}, ...}``."""
    shots = [int(k) for k in shots]
    twice = repeated_k(shots)
    if twice is not None:
        raise InputError("a number of references is given twice (each k is one row of "
                         "the table)", field="shots", value=twice)
    if isinstance(objects, str):  # one name, not its letters
        objects = [objects]
    objects = list(objects) if objects else dataset.objects()
    if not objects:
        raise InputError("no trials to evaluate (the dataset holds no object)",
                         file=dataset.root)
    cache = ResponseCache(dataset.cache_dir("supervisor") / "responses") if use_cache else None
    labeller = Labeller(backend, cache, max_attempts)
    jobs: list[_Job] = []
    trials: dict[tuple[str, str], Trial] = {}
    for obj in objects:
        # the data-collection trials: closed-loop runs (is_closed_loop) stay out, as they
        # do of the GSP's training and evaluation, even when a person annotated them
        annotated = [t for t in dataset.trials(obj)
                     if t.human_annotation is not None and not is_closed_loop(t)]
        if not annotated:
            raise InputError("no human-annotated trials to evaluate against",
                             file=dataset.root, field="object", value=obj)
        comps = ensure_composites(dataset, obj)
        for t in annotated:
            trials[(obj, t.trial_id)] = t
        ids = [t.trial_id for t in annotated]
        for k in shots:
            try:
                plan = fold_plan(ids, k, n_folds)
            except InputError as exc:
                raise InputError(f"{obj}: {exc.reason}", file=dataset.root, field=exc.field,
                                 value=exc.value) from None
            for f, (refs, targets) in enumerate(plan):
                ref_parts = []
                for r in refs:
                    h = trials[(obj, r)].human_annotation
                    assert h is not None
                    ref_parts.append(Reference(video_ref(r, comps[r]), h.t_grasp_s,
                                               h.t_deform_s))
                for tid in targets:
                    jobs.append(_Job(obj, k, f, tid, LabelRequest(
                        obj, video_ref(tid, comps[tid]), tuple(ref_parts))))
    # identical requests (k = 0 repeats across folds) are sent once
    unique: dict[str, LabelRequest] = {}
    for job in jobs:
        unique.setdefault(cache_key(backend, job.request), job.request)
    with ThreadPoolExecutor(max_workers=max(1, concurrency)) as pool:
        keys = list(unique)
        outcomes: dict[str, Outcome] = {}
        for key, outcome in zip(keys, pool.map(lambda key: labeller.label(unique[key]), keys),
                                strict=True):
            outcomes[key] = outcome
            if advance is not None:
                advance(1)
    return _score(jobs, outcomes, backend, trials, objects, shots)


def _score(jobs: list[_Job], outcomes: dict[str, Outcome], backend: Backend,
           trials: dict[tuple[str, str], Trial], objects: Sequence[str],
           shots: Sequence[int]) -> dict[str, Any]:
    per_object: dict[str, dict[str, Any]] = {}
    failures: list[dict[str, Any]] = []
    totals = {"requests": 0, "cache_hits": 0, "input_tokens": 0, "output_tokens": 0}
    for o in outcomes.values():
        for name in totals:
            totals[name] += getattr(o, name)
    for obj in objects:
        per_object[obj] = {}
        for k in shots:
            y_true, y_pred, n_targets, n_failed, folds = [], [], 0, 0, set()
            for job in (j for j in jobs if j.obj == obj and j.k == k):
                trial = trials[(obj, job.target)]
                truth = trial_states(trial, trial.human_annotation)
                assert truth is not None
                out = outcomes[cache_key(backend, job.request)]
                n_targets += 1
                folds.add(job.fold)
                if out.label is None:
                    n_failed += 1
                    failures.append({"object": obj, "k": k, "fold": job.fold,
                                     "trial_id": job.target, "reason": out.error})
                    pred = np.full(truth.shape, -1, dtype=np.int64)
                else:
                    pred = labels_from_times(step_times(trial), out.label.t_grasp_s,
                                             out.label.t_deform_s)
                y_true.append(truth)
                y_pred.append(pred)
            t, p = np.concatenate(y_true), np.concatenate(y_pred)
            per_object[obj][str(k)] = {
                "accuracy": accuracy(t, p), "f1": macro_f1(t, failed_as_wrong(t, p)),
                "folds": len(folds), "targets_per_fold": n_targets // max(len(folds), 1),
                "steps": int(t.size), "failed": n_failed}
    mean = {str(k): {m: metrics.mean(per_object[o][str(k)][m] for o in objects)
                     for m in ("accuracy", "f1")} for k in shots}
    reasons = Counter(str(f["reason"] or "unknown") for f in failures)
    return {"backend": backend.name, "model": backend.model,
            "prompt_version": prompt_versions(job.request for job in jobs),
            "shots": list(shots), "per_object": per_object, "mean": mean,
            "paper": PAPER_TABLE, "targets": len(jobs), "failures": failures,
            "failure_reasons": dict(reasons.most_common()), **totals}
