from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import accuracy_score, f1_score

from graspstate.data.store import Dataset
from graspstate.errors import InputError
from graspstate.evaluation.sg import PAPER_TABLE, evaluate_sg, fold_plan
from graspstate.features import labels_from_times, step_times, trial_states
from graspstate.supervisor.backends.base import BackendError
from graspstate.supervisor.backends.heuristic import HeuristicBackend
from graspstate.supervisor.cache import ResponseCache, cache_key
from graspstate.supervisor.prompt import LabelRequest, Reference
from graspstate.supervisor.runner import video_ref
from graspstate.supervisor.schema import parse_label
from graspstate.video import ensure_composites

IDS = ["t0", "t1", "t2", "t3"]


def test_fold_plan_matches_the_paper_counts() -> None:
    for k, n_targets in ((0, 4), (1, 3), (2, 2)):
        plan = fold_plan(IDS, k)
        assert len(plan) == 4
        for f, (refs, targets) in enumerate(plan):
            assert len(refs) == k and len(targets) == n_targets
            assert IDS[f] not in refs                   # references from the other folds
            assert not set(refs) & set(targets)
    assert fold_plan(IDS, 2)[0][0] == ["t1", "t2"]
    assert fold_plan(IDS, 2)[3][0] == ["t0", "t1"]
    with pytest.raises(InputError):
        fold_plan(IDS, 4)
    with pytest.raises(InputError):
        fold_plan(["a", "b"], 2)


def test_evaluation_scores_match_scikit_learn_on_the_same_labels(ds: Dataset) -> None:
    backend = HeuristicBackend()
    result = evaluate_sg(ds, backend, shots=(0, 1), objects=["rice_ball"])
    cache = ResponseCache(ds.cache_dir("supervisor") / "responses")
    comps = ensure_composites(ds, "rice_ball")
    trials = {t.trial_id: t for t in ds.trials("rice_ball") if t.human_annotation}
    for k in (0, 1):
        y_true, y_pred = [], []
        for refs, targets in fold_plan(sorted(trials), k):
            ref_parts = tuple(Reference(video_ref(r, comps[r]),
                                        trials[r].human_annotation.t_grasp_s,
                                        trials[r].human_annotation.t_deform_s) for r in refs)
            for tid in targets:
                req = LabelRequest("rice_ball", video_ref(tid, comps[tid]), ref_parts)
                reply = cache.get(cache_key(backend, req))     # what the evaluation saw
                lab = parse_label(reply.text, trials[tid].duration_s)
                y_pred.append(labels_from_times(step_times(trials[tid]), lab.t_grasp_s,
                                                lab.t_deform_s))
                y_true.append(trial_states(trials[tid], trials[tid].human_annotation))
        t, p = np.concatenate(y_true), np.concatenate(y_pred)
        cell = result["per_object"]["rice_ball"][str(k)]
        assert cell["accuracy"] == pytest.approx(accuracy_score(t, p))
        assert cell["f1"] == pytest.approx(f1_score(t, p, average="macro"))
        assert cell["targets_per_fold"] == 4 - k and cell["folds"] == 4


def test_unannotated_trials_are_never_targets_and_labels_are_not_written(ds: Dataset) -> None:
    before = {(t.object, t.trial_id): t.annotations for t in ds.trials()}
    result = evaluate_sg(ds, HeuristicBackend(), shots=(2,))
    assert result["per_object"]["paper_cup"]["2"]["steps"] == 4 * 2 * 14
    assert {(t.object, t.trial_id): t.annotations for t in ds.trials()} == before
    assert set(PAPER_TABLE) == {"rice_ball", "sandwich", "paper_cup"}


def test_an_interrupted_evaluation_sends_no_further_requests(ds: Dataset) -> None:
    calls = []

    class Counting(HeuristicBackend):
        def generate(self, request):  # type: ignore[no-untyped-def]
            calls.append(request)
            return super().generate(request)

    def interrupt(_: int) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        evaluate_sg(ds, Counting(), shots=(2,), objects=["paper_cup"], use_cache=False,
                    advance=interrupt)
    assert len(calls) <= 2          # of 8 distinct requests: nothing queued is sent


def test_a_negative_number_of_references_is_an_error() -> None:
    # it used to run as k = 0 and be reported as a "-1" row
    with pytest.raises(InputError, match=">= 0"):
        fold_plan(IDS, -1)
    with pytest.raises(InputError, match=">= 1"):
        fold_plan(IDS, 0, n_folds=0)


def test_a_number_of_references_given_twice_is_an_error(ds: Dataset) -> None:
    with pytest.raises(InputError, match="given twice") as err:
        evaluate_sg(ds, HeuristicBackend(), shots=(0, 1, 1), objects=["rice_ball"])
    assert err.value.field == "shots" and err.value.value == 1


def test_failures_are_counted_by_reason(ds: Dataset) -> None:
    class Broken(HeuristicBackend):
        def generate(self, request):
            raise BackendError("server down" if request.target.trial_id != "trial_3"
                               else "other")

    result = evaluate_sg(ds, Broken(), shots=(1,), objects=["rice_ball"], use_cache=False)
    assert result["targets"] == 12 and len(result["failures"]) == 12
    assert result["failure_reasons"] == {"request failed: server down": 9,
                                         "request failed: other": 3}
    assert list(result["failure_reasons"]) == ["request failed: server down",
                                               "request failed: other"]


def test_a_human_annotated_closed_loop_run_stays_out_of_the_folds(ds: Dataset) -> None:
    # a real-robot run stored in the training dataset and annotated for its stability score
    # (its ramp stops near the appropriate/excessive boundary) is not one of the paper's
    # data-collection trials: it used to become a fold member, a target and a reference
    from dataclasses import replace

    src = ds.load("rice_ball", "trial_0")
    ds.add_trials([replace(src, trial_id="cl-hsr-1",
                           extra={**src.extra, "control": {"steps": []}})])
    result = evaluate_sg(ds, HeuristicBackend(), shots=(1,), objects=["rice_ball"])
    cell = result["per_object"]["rice_ball"]["1"]
    assert (cell["folds"], cell["targets_per_fold"], cell["steps"]) == (4, 3, 4 * 3 * 14)


def test_too_few_annotated_trials_names_the_object_and_the_dataset(ds: Dataset) -> None:
    # was "shots=4: needs more than 4 annotated trials per object, has 4": which object?
    with pytest.raises(InputError, match="paper_cup") as err:
        evaluate_sg(ds, HeuristicBackend(), shots=(0, 4), objects=["paper_cup"])
    assert str(ds.root) in str(err.value) and err.value.value == 4


def test_a_dataset_with_no_trials_is_an_input_error(tmp_path) -> None:
    # `graspstate evaluate sg EMPTY` ended in a traceback ("ValueError: mean of no values")
    empty = Dataset.create(tmp_path / "empty")
    with pytest.raises(InputError, match="no trials") as err:
        evaluate_sg(empty, HeuristicBackend())
    assert err.value.file == str(empty.root)
