"""Label a dataset with a supervisor: references, retries with feedback, cache, resume.

Per object the runner picks ``k`` references among the human-annotated trials (the first
``k`` in natural trial-id order, unless exactly ``k`` are given), builds every trial's
composite video, and labels every trial that has no human annotation and no annotation from
the same source (``supervisor:<backend>:<model>``, plus ``@<endpoint>`` for a backend that
names its server) with the same prompt version, whatever its shots and references; the
summary's ``skip_reasons`` counts the skipped trials by reason (the existing label's shots
and references). ``relabel=True`` labels those trials again: a new annotation is appended
(the newest machine annotation is the active one); no annotation, human or machine, is ever
edited or removed. Each label is written with :meth:`Dataset.add_annotation` (atomic,
append-only) as soon as it is validated, so an interrupted run loses at most the requests in
flight, and the response cache makes the rerun replay them without sending anything. One run
at a time per dataset (a lock file).

Retries: an answer that fails validation is sent back with the reason
(:meth:`LabelRequest.with_feedback`) up to ``max_attempts`` requests in all; after that the
trial is recorded as failed with the last reason and nothing is written. A server that
cannot be reached stops the sending (see :class:`Labeller`).
"""

from __future__ import annotations

import contextlib
import fcntl
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from graspstate.data.store import Dataset
from graspstate.data.trial import Annotation, Trial, creation_order, is_closed_loop
from graspstate.errors import InputError
from graspstate.supervisor.backends.base import (
    Backend,
    BackendError,
    BackendReply,
    LabelResult,
    UnreachableError,
    check_reply,
)
from graspstate.supervisor.cache import ResponseCache, cache_key, request_identity
from graspstate.supervisor.prompt import (
    PROMPT_VERSION,
    LabelRequest,
    Reference,
    VideoRef,
    prompt_version,
    prompt_versions,
)
from graspstate.supervisor.schema import ParsedLabel
from graspstate.video import Composite, ensure_composites

DEFAULT_MAX_ATTEMPTS = 3


def source_of(backend: Backend) -> str:
    """``supervisor:<backend>:<model>``, with ``@<endpoint>`` when the backend names one."""
    base = f"supervisor:{backend.name}:{backend.model}"
    return f"{base}@{backend.endpoint}" if backend.endpoint else base


AUTHOR = "graspstate-sg"


def label_meta(shots: int, references: Sequence[str], version: str = PROMPT_VERSION
               ) -> dict[str, Any]:
    """How a supervisor label was made: prompt version, shots and reference trial ids."""
    return {"prompt_version": version, "shots": int(shots), "references": list(references)}


def prompt_version_of(annotation: Annotation) -> str | None:
    version = (annotation.meta or {}).get("prompt_version")
    return version if isinstance(version, str) else None


HUMAN_SKIP = "human annotation"
RELABEL_HINT = "; pass --relabel to add a new label"


def already_labelled(trial: Trial, source: str, version: str = PROMPT_VERSION) -> str | None:
    """Why ``trial`` needs no label from ``source``: it has a human annotation, or one from
    this source and prompt ``version`` (the newest, with its shots and references); else
    None."""
    if any(a.is_human for a in trial.annotations):
        return HUMAN_SKIP
    same = [a for a in trial.annotations
            if a.source == source and prompt_version_of(a) == version]
    if not same:
        return None
    meta = max(same, key=creation_order).meta or {}
    refs = meta.get("references")
    refs_text = ", ".join(map(str, refs)) if isinstance(refs, list) and refs else "none"
    return (f"labelled by {source} (prompt {version}, shots {meta.get('shots', '?')}, "
            f"references {refs_text})")


def video_ref(trial_id: str, composite: Composite) -> VideoRef:
    return VideoRef(trial_id, composite.video_path, composite.video_sha256, composite.fps,
                    composite.duration_s, composite.meta_path, composite.force_steps_N,
                    has_camera=composite.layout.camera is not None)


@dataclass
class Outcome:
    """One target labelled (or not): the label, the last reason, what it cost."""

    label: ParsedLabel | None
    error: str | None
    attempts: int = 0
    requests: int = 0
    cache_hits: int = 0
    input_tokens: int = 0
    output_tokens: int = 0
    model: str = ""


#: unreachable-server failures in a row, with no reply between, that stop the sending
UNREACHABLE_IN_A_ROW = 3


class Labeller:
    """Labels one request at a time (thread-safe): cache first, then the backend.

    A server that cannot be reached (:class:`UnreachableError`, after the SDK's own retries)
    stops the sending: when it has not answered once in this labeller's life and no other
    request is in flight (a wrong ``--base-url``, a server not started), or after
    ``UNREACHABLE_IN_A_ROW`` such failures with no answer between (it went away). Any answer
    counts, an HTTP error status too. Each request not sent while stopped fails at once,
    naming the failure that stopped it, instead of spending the SDK's retries on it; cached
    replies are still used. An answer that arrives after the stop (a request in flight) means
    the server is there: sending resumes. ``stopped`` holds the reason (None while sending).
    """

    def __init__(self, backend: Backend, cache: ResponseCache | None,
                 max_attempts: int = DEFAULT_MAX_ATTEMPTS) -> None:
        if max_attempts < 1:
            raise InputError("must be >= 1", field="attempts", value=max_attempts)
        self.backend = backend
        self.cache = cache
        self.max_attempts = max_attempts
        self.stopped: str | None = None
        self._answered = False
        self._unreachable_in_a_row = 0
        self._in_flight = 0
        self._lock = threading.Lock()

    def _send(self, request: LabelRequest) -> BackendReply:
        with self._lock:
            self._in_flight += 1
        try:
            reply = self.backend.generate(request)
        except UnreachableError as exc:
            with self._lock:
                self._in_flight -= 1
                self._unreachable_in_a_row += 1
                never = not self._answered and self._in_flight == 0
                if self.stopped is None and (
                        never or self._unreachable_in_a_row >= UNREACHABLE_IN_A_ROW):
                    self.stopped = f"sending stopped after the server could not be reached " \
                                   f"({exc})"
            raise
        except BaseException:  # an HTTP error status is an answer: the server is there
            self._heard()
            raise
        self._heard()
        return reply

    def _heard(self) -> None:
        with self._lock:
            self._in_flight -= 1
            self._answered = True
            self._unreachable_in_a_row = 0
            self.stopped = None

    def label(self, request: LabelRequest) -> Outcome:
        out = Outcome(None, None)
        for _ in range(self.max_attempts):
            out.attempts += 1
            key = cache_key(self.backend, request)
            reply = self.cache.get(key) if self.cache is not None else None
            if reply is not None:
                out.cache_hits += 1
            else:
                if self.stopped is not None:
                    out.error = f"not sent: {self.stopped}"
                    return out
                out.requests += 1
                try:
                    reply = self._send(request)
                except BackendError as exc:
                    out.error = f"request failed: {exc}"
                    return out
                if self.cache is not None:
                    self.cache.put(key, reply, request_identity(self.backend, request))
                out.input_tokens += reply.input_tokens
                out.output_tokens += reply.output_tokens
            out.model = reply.model
            result: LabelResult = check_reply(reply, request.duration_s)
            if result.label is not None:
                out.label, out.error = result.label, None
                return out
            out.error = result.error
            request = request.with_feedback(reply.text, result.error or "invalid")
        return out


@dataclass
class RunSummary:
    backend: str
    model: str
    shots: int
    prompt_version: str = PROMPT_VERSION  # of the requests sent (", "-joined when they differ)
    targets: int = 0
    labelled: int = 0
    skipped: int = 0
    requests: int = 0
    cache_hits: int = 0
    input_tokens: int = 0
    output_tokens: int = 0
    failures: list[dict[str, str]] = field(default_factory=list)
    skip_reasons: dict[str, int] = field(default_factory=dict)
    per_object: dict[str, dict[str, Any]] = field(default_factory=dict)

    def skip(self, reason: str) -> None:
        self.skipped += 1
        self.skip_reasons[reason] = self.skip_reasons.get(reason, 0) + 1

    def add(self, outcome: Outcome) -> None:
        self.requests += outcome.requests
        self.cache_hits += outcome.cache_hits
        self.input_tokens += outcome.input_tokens
        self.output_tokens += outcome.output_tokens

    def to_json(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in (
            "backend", "model", "shots", "prompt_version", "targets", "labelled", "skipped",
            "requests", "cache_hits", "input_tokens", "output_tokens", "failures",
            "skip_reasons", "per_object")}


@contextlib.contextmanager
def run_lock(path: Path) -> Iterator[None]:
    """Exclusive, non-blocking: a second concurrent run fails at once instead of racing."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+b") as fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            raise InputError("another `graspstate label` run holds this dataset's lock",
                             file=path) from exc
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def pick_references(trials: Sequence[Trial], shots: int,
                    chosen: Sequence[str] | None = None) -> list[Trial]:
    """``shots`` human-annotated trials: the named ones (exactly ``shots`` of them, no
    repeats), else the first in id order that are not closed-loop runs (which the SG
    evaluation and training leave out too). A named id that is no trial of the object, or
    one without a human annotation, is an :class:`InputError` listing the object's
    human-annotated trials."""
    annotated = [t for t in trials if t.human_annotation is not None]
    humans = [t for t in annotated if not is_closed_loop(t)]
    obj = trials[0].object if trials else "?"
    if chosen:
        if len(set(chosen)) != len(chosen) or len(chosen) != shots:
            repeat = " (with repeats)" if len(set(chosen)) != len(chosen) else ""
            raise InputError(f"object {obj!r}: {len(chosen)} references given{repeat} "
                             f"({', '.join(chosen)}) cannot supply exactly {shots} shots; "
                             f"give {shots} distinct reference trial ids", field="shots",
                             value=shots)
        by_id = {t.trial_id: t for t in annotated}  # a named run is the user's choice
        all_ids = {t.trial_id for t in trials}
        for c in chosen:
            if c not in all_ids:
                raise InputError(f"object {obj!r} has no such trial (its human-annotated "
                                 f"trials: {_some_ids(by_id)}; 'graspstate dataset info' "
                                 "lists every trial)", field="references", value=c)
            if c not in by_id:
                raise InputError(f"object {obj!r}: reference trial has no human annotation "
                                 f"(its human-annotated trials: {_some_ids(by_id)})",
                                 field="references", value=c)
        return [by_id[c] for c in chosen]
    if len(humans) < shots:
        runs = len(annotated) - len(humans)
        also = f" (and {runs} annotated closed-loop run(s), not used)" if runs else ""
        raise InputError(f"object {obj!r} has {len(humans)} human-annotated trials{also}, "
                         "fewer than the references asked for", field="shots", value=shots)
    return humans[:shots]


def _some_ids(ids: Sequence[str], limit: int = 10) -> str:
    """``a, b, c`` (the first ``limit``, then ``... (n in all)``), or ``none``."""
    ids = list(ids)
    if not ids:
        return "none"
    more = f", ... ({len(ids)} in all)" if len(ids) > limit else ""
    return ", ".join(ids[:limit]) + more


def label_dataset(dataset: Dataset, backend: Backend, *, shots: int,
                  objects: Sequence[str] | None = None, concurrency: int = 1,
                  use_cache: bool = True, max_attempts: int = DEFAULT_MAX_ATTEMPTS,
                  references: Sequence[str] | None = None, relabel: bool = False,
                  advance: Callable[[int], None] | None = None,
                  on_label: Callable[[str, str, Annotation], None] | None = None) -> RunSummary:
    """Label every unlabelled trial of ``objects`` (default all); see the module doc."""
    if shots < 0:
        raise InputError("must be >= 0", field="shots", value=shots)
    if concurrency < 1:
        raise InputError("must be >= 1", field="concurrency", value=concurrency)
    known = dataset.objects()
    if isinstance(objects, str):  # one name, not its letters
        objects = [objects]
    for obj in objects or []:
        if obj not in known:
            raise InputError("no such object in the dataset", file=dataset.root,
                             field="objects", value=obj)
    cache = ResponseCache(dataset.cache_dir("supervisor") / "responses") if use_cache else None
    labeller = Labeller(backend, cache, max_attempts)
    source = source_of(backend)
    summary = RunSummary(backend.name, backend.model, shots)
    with run_lock(dataset.cache_dir("supervisor") / ".label.lock"):
        jobs: list[tuple[Trial, LabelRequest, list[str]]] = []
        for obj in objects or known:
            trials = list(dataset.trials(obj))
            refs = pick_references(trials, shots, references)
            todo = []
            for t in trials:
                # a composite has a camera panel exactly when its trial has a camera
                version = prompt_version([t.camera_path is not None,
                                          *(r.camera_path is not None for r in refs)])
                reason = already_labelled(t, source, version)
                if reason is None or (relabel and reason != HUMAN_SKIP):
                    todo.append(t)
                else:
                    summary.skip(reason if reason == HUMAN_SKIP else reason + RELABEL_HINT)
            summary.per_object[obj] = {"trials": len(trials), "targets": len(todo),
                                       "references": [r.trial_id for r in refs]}
            if not todo:
                continue
            comps = ensure_composites(dataset, obj)
            ref_parts = tuple(
                Reference(video_ref(r.trial_id, comps[r.trial_id]),
                          r.human_annotation.t_grasp_s, r.human_annotation.t_deform_s)
                for r in refs if r.human_annotation is not None)
            for t in todo:
                req = LabelRequest(obj, video_ref(t.trial_id, comps[t.trial_id]), ref_parts)
                jobs.append((t, req, [r.trial_id for r in refs]))
        summary.targets = len(jobs)
        if jobs:  # the versions this run's requests carry (sg-2+no-camera for camera-less ones)
            summary.prompt_version = prompt_versions(req for _, req, _ in jobs)
        pool = ThreadPoolExecutor(max_workers=concurrency)
        try:
            futures = {pool.submit(labeller.label, req): (t, req, ref_ids)
                       for t, req, ref_ids in jobs}
            for fut in as_completed(futures):
                trial, req, ref_ids = futures[fut]
                outcome = fut.result()
                summary.add(outcome)
                if outcome.label is not None:
                    ann = Annotation(outcome.label.t_grasp_s, outcome.label.t_deform_s, source,
                                     AUTHOR, reasoning=outcome.label.reasoning,
                                     meta=label_meta(shots, ref_ids, req.prompt_version))
                    dataset.add_annotation(trial.object, trial.trial_id, ann)
                    summary.labelled += 1
                    if on_label is not None:
                        on_label(trial.object, trial.trial_id, ann)
                else:
                    summary.failures.append({"object": trial.object, "trial_id": trial.trial_id,
                                             "reason": outcome.error or "unknown"})
                if advance is not None:
                    advance(1)
        finally:
            # an interrupt or an error stops the queue: requests not yet started are
            # cancelled; those in flight finish (their replies go to the cache)
            pool.shutdown(wait=True, cancel_futures=True)
    return summary


