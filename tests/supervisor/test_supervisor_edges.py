"""Supervisor parsing, runner, heuristic and SG-evaluation decisions that no other test
pinned down (found by a mutation audit: each test fails on a small plausible bug)."""

from __future__ import annotations

import json
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from sklearn.metrics import accuracy_score, f1_score

from graspstate.data.store import Dataset
from graspstate.data.trial import Annotation
from graspstate.errors import InputError
from graspstate.evaluation.sg import evaluate_sg, fold_plan
from graspstate.features import labels_from_times, step_times, trial_states
from graspstate.supervisor.backends import heuristic
from graspstate.supervisor.backends.base import (
    Backend,
    BackendError,
    BackendReply,
    UnreachableError,
)
from graspstate.supervisor.backends.heuristic import (
    Calibration,
    FrameSignals,
    HeuristicBackend,
    crossing_time,
    predict,
    signals_from_taxels,
)
from graspstate.supervisor.cache import ResponseCache, cache_key
from graspstate.supervisor.prompt import LabelRequest, Reference, VideoRef
from graspstate.supervisor.runner import (
    HUMAN_SKIP,
    Labeller,
    already_labelled,
    label_dataset,
    video_ref,
)
from graspstate.supervisor.schema import LabelError, parse_label
from graspstate.video import ensure_composites


def answer(**kw: object) -> str:
    base = {"reasoning": "r", "t_grasp": "00:01.3", "t_deform": "00:03.3"}
    base.update(kw)
    return json.dumps(base)


# ------------------------------------------------------------------- schema
def test_grasp_and_deformation_at_the_same_moment_is_a_valid_answer() -> None:
    lab = parse_label(answer(t_grasp="00:02.0", t_deform="00:02.0"), 5.0)
    assert (lab.t_grasp_s, lab.t_deform_s) == (2.0, 2.0)


def test_only_the_overlays_rounding_past_the_end_is_clamped() -> None:
    assert parse_label(answer(t_deform="00:05.05"), 5.0).t_deform_s == 5.0
    with pytest.raises(LabelError, match=r"t_deform=00:05\.1 is after the end"):
        parse_label(answer(t_deform="00:05.1"), 5.0)


def test_a_plain_code_fence_is_accepted() -> None:
    assert parse_label("```\n" + answer() + "\n```", 5.0).t_grasp_s == 1.3


# -------------------------------------------------------------------- cache
def test_the_cache_key_covers_both_times_of_every_reference() -> None:
    """A corrected human t_deform on a reference must not replay the answer given to the
    old one."""
    backend = HeuristicBackend()
    ref = VideoRef("r1", Path("/x/r1.mp4"), "sha-1", 15.0, 6.0)
    base = LabelRequest("sandwich", _req("t").target, (Reference(ref, 1.25, 3.5),))
    keys = {cache_key(backend, base),
            cache_key(backend, LabelRequest("sandwich", base.target, (Reference(ref, 1.25, 3.6),))),
            cache_key(backend, LabelRequest("sandwich", base.target, (Reference(ref, 1.3, 3.5),)))}
    assert len(keys) == 3


def test_a_cached_reply_of_another_format_version_is_not_used(tmp_path: Path) -> None:
    backend = HeuristicBackend()
    cache = ResponseCache(tmp_path / "responses")
    key = cache_key(backend, _req("t"))
    reply = BackendReply(answer(), "frames-v4", finish_reason="STOP")
    cache.put(key, reply, {})
    assert cache.get(key) == reply
    (path,) = (tmp_path / "responses").rglob(f"{key}.json")
    doc = json.loads(path.read_text())
    doc["format_version"] = 2
    path.write_text(json.dumps(doc))
    assert cache.get(key) is None


# ------------------------------------------------------------------- runner
def _req(tid: str) -> LabelRequest:
    return LabelRequest("sandwich", VideoRef(tid, Path(f"/x/{tid}.mp4"), f"sha-{tid}", 15.0,
                                             6.0))


class _Gated(Backend):
    """``script[target]``: "down" (unreachable), "answer", or "gate-down" / "gate-answer"
    (the same once ``gate`` is set; the call waits for it)."""

    name = "gated"
    model = "m"

    def __init__(self, script: dict[str, str]) -> None:
        self.script = script
        self.gate = threading.Event()
        self.sent: list[str] = []

    def generate(self, request: LabelRequest) -> BackendReply:
        tid = request.target.trial_id
        self.sent.append(tid)
        what = self.script[tid]
        if what.startswith("gate-"):
            assert self.gate.wait(30)
            what = what[len("gate-"):]
        if what == "down":
            raise UnreachableError(f"connection refused ({tid})")
        return BackendReply(answer(t_grasp="00:01.0", t_deform="00:02.0"), "m",
                            finish_reason="STOP")


def _stop_while_in_flight(backend: _Gated, labeller: Labeller, pool: ThreadPoolExecutor):
    """Request "a" in flight (held at the gate), then b, c, d unreachable: stopped."""
    slow = pool.submit(labeller.label, _req("a"))
    deadline = time.monotonic() + 30
    while "a" not in backend.sent:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    for tid in "bcd":
        assert labeller.label(_req(tid)).error == f"request failed: connection refused ({tid})"
    assert labeller.stopped is not None and "(connection refused (d))" in labeller.stopped
    assert labeller.label(_req("e")).error.startswith("not sent: sending stopped")
    assert "e" not in backend.sent
    return slow


def test_an_answer_arriving_after_the_stop_resumes_the_sending() -> None:
    backend = _Gated({"a": "gate-answer", "b": "down", "c": "down", "d": "down",
                      "e": "answer", "f": "answer"})
    labeller = Labeller(backend, None, max_attempts=1)
    with ThreadPoolExecutor(max_workers=1) as pool:
        slow = _stop_while_in_flight(backend, labeller, pool)
        backend.gate.set()
        assert slow.result(timeout=30).label is not None
    assert labeller.stopped is None                      # the server is there after all
    out = labeller.label(_req("f"))
    assert out.label is not None and out.requests == 1 and backend.sent[-1] == "f"


def test_the_stop_keeps_naming_the_failure_that_stopped_it() -> None:
    backend = _Gated({"a": "gate-down", "b": "down", "c": "down", "d": "down", "e": "answer"})
    labeller = Labeller(backend, None, max_attempts=1)
    with ThreadPoolExecutor(max_workers=1) as pool:
        slow = _stop_while_in_flight(backend, labeller, pool)
        backend.gate.set()
        assert slow.result(timeout=30).error == "request failed: connection refused (a)"
    assert labeller.stopped == ("sending stopped after the server could not be reached "
                                "(connection refused (d))")


def test_a_trial_with_a_human_annotation_after_a_machine_one_is_not_relabelled(
        ds: Dataset) -> None:
    """A person corrected a machine label (appended after it): the trial is human-annotated
    and no supervisor labels it again, whatever the order of its annotations."""
    machine = Annotation(1.0, 2.0, "supervisor:gemini:g", "g",
                         created_at="2026-01-01T00:00:00+00:00")
    human = Annotation(1.2, 2.4, "human", "corrector", created_at="2026-02-01T00:00:00+00:00")
    ds.add_annotation("paper_cup", "new_4", machine)
    ds.add_annotation("paper_cup", "new_4", human)
    trial = ds.load("paper_cup", "new_4")
    assert already_labelled(trial, "supervisor:heuristic:frames-v4") == HUMAN_SKIP
    summary = label_dataset(ds, HeuristicBackend(), shots=1, objects=["paper_cup"])
    assert (summary.targets, summary.labelled) == (0, 0)
    assert summary.skip_reasons == {HUMAN_SKIP: 5}
    assert ds.load("paper_cup", "new_4").annotations == [machine, human]


# ---------------------------------------------------------------- heuristic
def test_a_signal_that_never_reaches_its_threshold_gives_the_last_frames_time() -> None:
    t = np.arange(5) * 0.1 + 0.05
    s = np.array([0.0, 0.1, 0.2, 0.3, 0.2])
    assert crossing_time(s, t, 0.9) == pytest.approx(0.45)
    assert crossing_time(s, t, 0.25) == pytest.approx(0.35)


def test_the_smoothing_keeps_the_first_and_last_frames() -> None:
    """A running median of 3 with the ends repeated: a pressure still rising at the last
    frame keeps its last value (zero padding halved it)."""
    z = np.zeros((4, 2, 16))
    z[:, 0, :] = np.array([1.0, 0.0, 0.5, 1.0])[:, None]
    sig = signals_from_taxels(np.arange(4) * 0.1, z)
    assert np.allclose(sig.pressure, [1.0, 0.5, 0.5, 1.0])


def _signals(contact, pressure, camera=None) -> FrameSignals:
    t = np.arange(len(contact)) * 0.1
    gray = None if camera is None else np.asarray(camera, float)[:, None, None] * np.ones(
        (1, 2, 2))
    return FrameSignals(t, np.asarray(contact, float), np.asarray(pressure, float), gray)


def test_the_camera_cue_needs_a_camera_on_every_reference() -> None:
    contact = [0, 0, 0.5, 1, 1, 1, 1, 1, 1, 1]
    pressure = [0, 0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8]
    target = _signals(contact, pressure, [0, 0, 0, 0, 0, 0, 0, 0.5, 0.6, 0.7])
    cal = Calibration((0.5, 0.5), ({"pressure": 0.45, "camera": 0.3}, {"pressure": 0.45}),
                      "2 references")
    t_g, t_d, reason = predict(target, cal, 1.0)
    assert "pressure cue" in reason
    assert (t_g, t_d) == (pytest.approx(0.2), pytest.approx(0.6))   # camera: 0.7 s


def test_the_grasp_time_is_the_mean_over_three_references() -> None:
    sig = _signals(np.arange(10) / 10.0, np.zeros(10))
    cal = Calibration((0.1, 0.2, 0.6), ({"pressure": 2.0},) * 3, "3 references")
    t_g, _, _ = predict(sig, cal, 1.0)
    assert t_g == pytest.approx((0.1 + 0.2 + 0.6) / 3)   # the median would be 0.2


def test_each_video_is_decoded_once(template_ds: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    decoded: list[str] = []
    real = heuristic.frame_signals

    def counting(video, composite):
        decoded.append(Path(video).name)
        return real(video, composite)

    monkeypatch.setattr(heuristic, "frame_signals", counting)
    ds = Dataset(template_ds)
    comps = ensure_composites(ds, "rice_ball")
    refs = tuple(Reference(video_ref(r, comps[r]), ds.load("rice_ball", r).human_annotation
                           .t_grasp_s, ds.load("rice_ball", r).human_annotation.t_deform_s)
                 for r in ("trial_0", "trial_1"))
    backend = HeuristicBackend()
    for target in ("trial_2", "trial_3", "trial_2"):
        backend.generate(LabelRequest("rice_ball", video_ref(target, comps[target]), refs))
    assert sorted(decoded) == sorted({*decoded}) and len(decoded) == 4


# ------------------------------------------------------------ SG evaluation
IDS8 = [f"t{i}" for i in range(8)]


def test_the_references_are_the_first_trial_of_each_following_fold() -> None:
    # 8 trials in 4 folds of 2: [t0 t1] [t2 t3] [t4 t5] [t6 t7]
    plan = fold_plan(IDS8, 2)
    assert [refs for refs, _ in plan] == [["t2", "t4"], ["t4", "t6"], ["t6", "t0"],
                                          ["t0", "t2"]]
    assert plan[0][1] == [t for t in IDS8 if t not in ("t2", "t4")]


def test_k_references_need_k_plus_one_folds() -> None:
    with pytest.raises(InputError, match="4 references need 5 folds, the object gives 4"):
        fold_plan(IDS8, 4)
    assert len(fold_plan(IDS8, 3)) == 4


def test_as_many_references_as_trials_is_named_as_too_few_trials() -> None:
    with pytest.raises(InputError, match="needs more than 4 annotated trials per object, "
                                         "has 4"):
        fold_plan(["a", "b", "c", "d"], 4)


def test_an_object_with_fewer_trials_than_folds_uses_one_fold_per_trial() -> None:
    plan = fold_plan(["a", "b", "c"], 1)
    assert plan == [(["b"], ["a", "c"]), (["c"], ["a", "b"]), (["a"], ["b", "c"])]


def test_a_failed_label_counts_as_wrong_on_every_step(ds: Dataset) -> None:
    """Checked against scikit-learn: a failed target matches nothing for accuracy, and its
    steps are given the class (truth + 1) mod 3 for F1."""

    class FailsOnTrial3(HeuristicBackend):
        def generate(self, request):  # type: ignore[no-untyped-def]
            if request.target.trial_id == "trial_3":
                raise BackendError("server error 500")
            return super().generate(request)

    backend = FailsOnTrial3()
    result = evaluate_sg(ds, backend, shots=(1,), objects=["rice_ball"])
    cell = result["per_object"]["rice_ball"]["1"]
    assert cell["failed"] == 3
    cache = ResponseCache(ds.cache_dir("supervisor") / "responses")
    comps = ensure_composites(ds, "rice_ball")
    trials = {t.trial_id: t for t in ds.trials("rice_ball") if t.human_annotation}
    y_true, y_acc, y_f1 = [], [], []
    for refs, targets in fold_plan(sorted(trials), 1):
        ref_parts = tuple(Reference(video_ref(r, comps[r]),
                                    trials[r].human_annotation.t_grasp_s,
                                    trials[r].human_annotation.t_deform_s) for r in refs)
        for tid in targets:
            truth = trial_states(trials[tid], trials[tid].human_annotation)
            if tid == "trial_3":
                y_acc.append(np.full(truth.shape, -1))
                y_f1.append((truth + 1) % 3)
            else:
                req = LabelRequest("rice_ball", video_ref(tid, comps[tid]), ref_parts)
                lab = parse_label(cache.get(cache_key(backend, req)).text,
                                  trials[tid].duration_s)
                pred = labels_from_times(step_times(trials[tid]), lab.t_grasp_s,
                                         lab.t_deform_s)
                y_acc.append(pred)
                y_f1.append(pred)
            y_true.append(truth)
    t = np.concatenate(y_true)
    assert cell["accuracy"] == pytest.approx(accuracy_score(t, np.concatenate(y_acc)))
    assert cell["f1"] == pytest.approx(f1_score(t, np.concatenate(y_f1), average="macro"))
    assert cell["accuracy"] < 1.0


def test_an_evaluation_whose_every_label_failed_scores_zero(ds: Dataset) -> None:
    class Down(HeuristicBackend):
        def generate(self, request):  # type: ignore[no-untyped-def]
            raise BackendError("server error 500")

    result = evaluate_sg(ds, Down(), shots=(0,), objects=["paper_cup"], use_cache=False)
    cell = result["per_object"]["paper_cup"]["0"]
    assert cell["failed"] == 16 and cell["accuracy"] == 0.0 and cell["f1"] == 0.0
