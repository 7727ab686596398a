from __future__ import annotations

import json
import threading
import time
from types import SimpleNamespace

import pytest

from graspstate.data.store import Dataset
from graspstate.data.trial import Annotation
from graspstate.errors import InputError
from graspstate.evaluation.sg import evaluate_sg
from graspstate.supervisor.backends.base import BackendError, UnreachableError
from graspstate.supervisor.backends.heuristic import HeuristicBackend
from graspstate.supervisor.prompt import PROMPT_VERSION
from graspstate.supervisor.runner import (
    UNREACHABLE_IN_A_ROW,
    already_labelled,
    label_dataset,
    label_meta,
    pick_references,
    prompt_version_of,
    run_lock,
)

from .synthetic import make_trial

SOURCE = "supervisor:heuristic:frames-v4"


def _sources(ds: Dataset) -> dict[tuple[str, str], list[str]]:
    return {(t.object, t.trial_id): [a.source for a in t.annotations] for t in ds.trials()}


def test_labels_every_unannotated_trial_once_and_keeps_humans(ds: Dataset) -> None:
    before = {(t.object, t.trial_id): t.annotations for t in ds.trials()}
    summary = label_dataset(ds, HeuristicBackend(), shots=2)
    assert summary.targets == 3 and summary.labelled == 3 and not summary.failures
    assert summary.skipped == 8
    for t in ds.trials():
        old = before[(t.object, t.trial_id)]
        if old:                                     # human-annotated: untouched
            assert t.annotations == old
        else:
            (ann,) = t.annotations
            assert ann.source == SOURCE and ann.reasoning
            assert prompt_version_of(ann) == PROMPT_VERSION
            assert ann.meta == {"prompt_version": PROMPT_VERSION, "shots": 2,
                                "references": ["trial_0", "trial_1"]}
    again = label_dataset(ds, HeuristicBackend(), shots=2)
    assert (again.targets, again.requests, again.labelled) == (0, 0, 0)
    assert all(len(v) == 1 for v in _sources(ds).values())


def test_rerun_after_losing_labels_answers_from_the_cache(ds: Dataset) -> None:
    label_dataset(ds, HeuristicBackend(), shots=1)
    # throw the labels away (as if the run had died before writing them)
    for t in ds.trials():
        if t.human_annotation is None:
            path = ds.trial_dir(t.object, t.trial_id) / "annotations.json"
            doc = json.loads(path.read_text())
            doc["annotations"] = []
            path.write_text(json.dumps(doc))
    summary = label_dataset(ds, HeuristicBackend(), shots=1)
    assert summary.labelled == 3 and summary.requests == 0 and summary.cache_hits == 3


def test_a_newer_prompt_version_relabels_but_other_sources_do_not_block() -> None:
    current = label_meta(2, ["a"])
    t = SimpleNamespace(annotations=[
        Annotation(1.0, 2.0, SOURCE, "graspstate-sg", meta={**current, "prompt_version": "sg-0"})])
    assert already_labelled(t, SOURCE) is None  # type: ignore[arg-type]
    t.annotations.append(Annotation(1.0, 2.0, "supervisor:gemini:g", "x", meta=current))
    assert already_labelled(t, SOURCE) is None  # type: ignore[arg-type]
    t.annotations.append(Annotation(1.0, 2.0, SOURCE, "x", meta=current))
    reason = already_labelled(t, SOURCE)  # type: ignore[arg-type]
    assert reason == (f"labelled by {SOURCE} (prompt {PROMPT_VERSION}, shots 2, "
                      "references a)")


def test_fewer_references_than_shots_is_an_error_naming_object_shots_and_references(
        ds: Dataset) -> None:
    with pytest.raises(InputError) as exc:
        label_dataset(ds, HeuristicBackend(), shots=2, objects=["rice_ball"],
                      references=["trial_0"])
    text = str(exc.value)
    assert "shots=2" in text and "'rice_ball'" in text and "trial_0" in text
    assert all(not a for a in _machine(ds).values())          # nothing was written


def _machine(ds: Dataset) -> dict[str, list[Annotation]]:
    return {f"{t.object}/{t.trial_id}": [a for a in t.annotations if not a.is_human]
            for t in ds.trials() if t.human_annotation is None}


def test_rerun_with_other_shots_says_why_it_skips_and_relabel_appends(ds: Dataset) -> None:
    humans = {(t.object, t.trial_id): t.annotations for t in ds.trials()
              if t.human_annotation is not None}
    label_dataset(ds, HeuristicBackend(), shots=2)
    again = label_dataset(ds, HeuristicBackend(), shots=1)
    assert (again.labelled, again.targets, again.skipped) == (0, 0, 11)
    assert again.skip_reasons == {
        "human annotation": 8,
        f"labelled by {SOURCE} (prompt {PROMPT_VERSION}, shots 2, references trial_0, "
        "trial_1); pass --relabel to add a new label": 3}
    first = _machine(ds)
    relabel = label_dataset(ds, HeuristicBackend(), shots=1, relabel=True)
    assert (relabel.labelled, relabel.skipped) == (3, 8)
    assert relabel.skip_reasons == {"human annotation": 8}
    for key, anns in _machine(ds).items():
        assert anns[:1] == first[key] and len(anns) == 2        # the old label is kept
        assert anns[1].meta["shots"] == 1
    for t in ds.trials():
        if t.human_annotation is not None:
            assert t.annotations == humans[(t.object, t.trial_id)]
        else:
            assert t.active_annotation.meta["shots"] == 1       # the newest one is used


def test_references_are_human_annotated_trials(ds: Dataset) -> None:
    trials = list(ds.trials("paper_cup"))
    assert [t.trial_id for t in pick_references(trials, 2)] == ["trial_0", "trial_1"]
    assert [t.trial_id for t in pick_references(trials, 1, ["trial_3"])] == ["trial_3"]
    with pytest.raises(InputError, match="no human annotation"):
        pick_references(trials, 1, ["new_4"])
    with pytest.raises(InputError, match="fewer than"):
        pick_references(trials, 5)


def test_a_reference_that_is_no_trial_names_the_object_and_the_candidates(
        ds: Dataset) -> None:
    trials = list(ds.trials("paper_cup"))
    with pytest.raises(InputError) as err:
        pick_references(trials, 1, ["nope"])
    assert err.value.field == "references" and err.value.value == "nope"
    assert err.value.reason == ("object 'paper_cup' has no such trial (its human-annotated "
                                "trials: trial_0, trial_1, trial_2, trial_3; 'graspstate "
                                "dataset info' lists every trial)")
    with pytest.raises(InputError, match=r"no human annotation \(its human-annotated trials: "
                                         r"trial_0, trial_1, trial_2, trial_3\)"):
        pick_references(trials, 1, ["new_4"])


def test_objects_filter_and_unknown_object(ds: Dataset) -> None:
    summary = label_dataset(ds, HeuristicBackend(), shots=0, objects=["paper_cup"])
    assert summary.labelled == 1 and list(summary.per_object) == ["paper_cup"]
    with pytest.raises(InputError, match="no such object"):
        label_dataset(ds, HeuristicBackend(), shots=0, objects=["teapot"])


def test_a_second_concurrent_run_is_refused(ds: Dataset) -> None:
    with run_lock(ds.cache_dir("supervisor") / ".label.lock"), pytest.raises(
            InputError, match="another"):
        label_dataset(ds, HeuristicBackend(), shots=0)


def test_concurrency_gives_the_same_labels(ds: Dataset, tmp_path) -> None:
    import shutil
    other = tmp_path / "copy"
    shutil.copytree(ds.root, other)
    label_dataset(ds, HeuristicBackend(), shots=2, concurrency=1, use_cache=False)
    label_dataset(Dataset(other), HeuristicBackend(), shots=2, concurrency=3, use_cache=False)
    def times(d: Dataset) -> dict:
        return {(t.object, t.trial_id): (t.active_annotation.t_grasp_s,
                                         t.active_annotation.t_deform_s) for t in d.trials()}
    assert times(ds) == times(Dataset(other))


class _Counting(HeuristicBackend):
    """Counts the requests that reach the backend."""

    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def generate(self, request):  # type: ignore[no-untyped-def]
        self.calls += 1
        return super().generate(request)


def test_an_interrupted_run_sends_no_further_requests(ds: Dataset) -> None:
    backend = _Counting()

    def interrupt(*_: object) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        label_dataset(ds, backend, shots=1, on_label=interrupt, use_cache=False)
    # 3 targets: the first label, at most one request already in flight, nothing queued
    assert backend.calls <= 2
    assert sum(len(a) for a in _machine(ds).values()) == 1


def test_a_trial_without_camera_is_labelled_under_its_own_prompt_version(
        ds: Dataset, tmp_path) -> None:
    bare = make_trial(tmp_path, "paper_cup", "bare_9", contact_step=2, deform_step=10,
                      seed=7, camera=False, annotate=False)
    ds.add_trials([bare])
    summary = label_dataset(ds, HeuristicBackend(), shots=2, objects=["paper_cup"])
    assert summary.prompt_version == f"{PROMPT_VERSION}, {PROMPT_VERSION}+no-camera"
    versions = {t.trial_id: prompt_version_of(t.annotations[-1])
                for t in ds.trials("paper_cup") if t.human_annotation is None}
    assert versions == {"new_4": PROMPT_VERSION, "bare_9": PROMPT_VERSION + "+no-camera"}
    # a label made with the camera wording does not count as done for a camera-less trial
    ds2 = Dataset.create(tmp_path / "ds2")
    ds2.add_trials([make_trial(tmp_path, "paper_cup", "bare_9", contact_step=2,
                               deform_step=10, seed=7, camera=False, annotate=False)])
    old = Annotation(1.0, 3.0, SOURCE, "graspstate-sg", meta=label_meta(0, []))
    ds2.add_annotation("paper_cup", "bare_9", old)
    (trial,) = ds2.trials("paper_cup")
    assert already_labelled(trial, SOURCE) is not None                    # camera wording
    assert already_labelled(trial, SOURCE, PROMPT_VERSION + "+no-camera") is None
    summary = label_dataset(ds2, HeuristicBackend(), shots=0)
    assert (summary.targets, summary.labelled) == (1, 1)
    assert summary.prompt_version == PROMPT_VERSION + "+no-camera"
    (trial,) = ds2.trials("paper_cup")
    assert prompt_version_of(trial.annotations[-1]) == PROMPT_VERSION + "+no-camera"


def test_an_annotated_closed_loop_run_is_not_a_default_reference(ds: Dataset) -> None:
    """``cl-...`` sorts before ``trial_...``: an annotated closed-loop run used to become the
    first default reference, though the SG evaluation and training leave such runs out."""
    from dataclasses import replace

    trials = list(ds.trials("paper_cup"))
    human = next(t for t in trials if t.human_annotation is not None)
    run = replace(human, trial_id="cl-s0-01", extra={**human.extra, "control": {"steps": []}})
    both = [run, *trials]
    assert [t.trial_id for t in pick_references(both, 2)] == ["trial_0", "trial_1"]
    assert [t.trial_id for t in pick_references(both, 1, ["cl-s0-01"])] == ["cl-s0-01"]
    n = sum(t.human_annotation is not None for t in trials)
    with pytest.raises(InputError, match=r"and 1 annotated closed-loop run\(s\), not used"):
        pick_references(both, n + 1)


class _Flaky(HeuristicBackend):
    """Unreachable on the calls numbered in ``down`` (1-based), the heuristic otherwise."""

    def __init__(self, down: set[int]) -> None:
        super().__init__()
        self.down = down
        self.calls = 0

    def generate(self, request):  # type: ignore[no-untyped-def]
        self.calls += 1
        if self.calls in self.down:
            raise UnreachableError(f"connection refused (call {self.calls})")
        return super().generate(request)


def test_a_server_never_reached_stops_the_sending_at_the_first_failure(ds: Dataset) -> None:
    backend = _Flaky(down=set(range(1, 100)))
    summary = label_dataset(ds, backend, shots=1, use_cache=False)
    assert backend.calls == 1 and summary.requests == 1
    reasons = sorted(f["reason"] for f in summary.failures)
    assert len(reasons) == 3 and reasons[-1] == "request failed: connection refused (call 1)"
    assert reasons[:2] == ["not sent: sending stopped after the server could not be reached "
                           "(connection refused (call 1))"] * 2
    assert not any(_machine(ds).values())


def test_a_server_that_answered_is_given_several_failures_in_a_row(ds: Dataset) -> None:
    # answered on calls 1, 3, 6; one failure (2) and two in a row (4, 5) keep it sending;
    # the third in a row (7, 8, 9) stops it, and the last 3 of the 12 targets are not sent
    assert UNREACHABLE_IN_A_ROW == 3
    backend = _Flaky(down={2, 4, 5, 7, 8, 9, 10, 11, 12})
    result = evaluate_sg(ds, backend, shots=(1,), objects=["rice_ball"], use_cache=False)
    assert result["targets"] == 12 and backend.calls == 9 and result["requests"] == 9
    stopped = ("not sent: sending stopped after the server could not be reached "
               "(connection refused (call 9))")
    assert result["failure_reasons"] == {
        **{f"request failed: connection refused (call {n})": 1 for n in (2, 4, 5, 7, 8, 9)},
        stopped: 3}


def test_one_object_name_as_a_string_is_that_object(ds: Dataset) -> None:
    # objects="rice_ball" was read letter by letter: "objects='r': no such object"
    summary = label_dataset(ds, HeuristicBackend(), shots=1, objects="rice_ball")
    assert list(summary.per_object) == ["rice_ball"]
    result = evaluate_sg(ds, HeuristicBackend(), shots=(1,), objects="paper_cup")
    assert list(result["per_object"]) == ["paper_cup"]


class _Scripted(HeuristicBackend):
    """Call n (1-based) does ``script[n]``: "down" (unreachable), "500" (an HTTP error), a
    float (answer after that many seconds); calls past the script answer at once."""

    def __init__(self, script: dict[int, object]) -> None:
        super().__init__()
        self.script = script
        self.calls = 0
        self._lock = threading.Lock()

    def generate(self, request):  # type: ignore[no-untyped-def]
        with self._lock:
            self.calls += 1
            n = self.calls
        what = self.script.get(n, 0.0)
        if what == "down":
            time.sleep(0.05)
            raise UnreachableError(f"connection refused (call {n})")
        if what == "500":
            raise BackendError("OpenAI-compatible server error 500: boom")
        time.sleep(float(what))  # type: ignore[arg-type]
        return super().generate(request)


def test_an_http_error_between_refusals_is_an_answer(ds: Dataset) -> None:
    # OK, refused, 500, refused, 500, refused: the server answered on calls 3 and 5, so
    # "three refusals with no answer between" never happened (it stopped the run)
    backend = _Scripted({2: "down", 3: "500", 4: "down", 5: "500", 6: "down"})
    result = evaluate_sg(ds, backend, shots=(1,), objects=["rice_ball"], use_cache=False)
    assert backend.calls == 12 and result["requests"] == 12
    assert not any(r.startswith("not sent") for r in result["failure_reasons"])


def test_a_refusal_while_others_are_in_flight_does_not_stop_a_server_that_answers(
        ds: Dataset) -> None:
    # concurrency 4: call 1 was refused first, before the other three (answered) came back,
    # and the "never answered" rule stopped half the run
    backend = _Scripted({1: "down", 2: 0.3, 3: 0.3, 4: 0.3})
    result = evaluate_sg(ds, backend, shots=(1,), objects=["rice_ball"], use_cache=False,
                         concurrency=4)
    assert backend.calls == 12
    assert list(result["failure_reasons"]) == ["request failed: connection refused (call 1)"]
