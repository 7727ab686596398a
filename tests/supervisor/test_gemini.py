"""The google-genai SDK against a local server that speaks the Gemini REST protocol."""

from __future__ import annotations

import base64
import json
import logging
import re
from collections.abc import Iterator

import pytest

from graspstate.data.store import Dataset
from graspstate.supervisor.backends import gemini
from graspstate.supervisor.backends.base import BackendError, UnreachableError
from graspstate.supervisor.backends.gemini import DEFAULT_MODEL, GeminiBackend
from graspstate.supervisor.prompt import LabelRequest, Reference
from graspstate.supervisor.runner import label_dataset, video_ref
from graspstate.supervisor.schema import LABEL_JSON_SCHEMA
from graspstate.video import ensure_composites

from .servers import GeminiServer, Reply, closed_port_url, gemini_error


@pytest.fixture
def server() -> Iterator[GeminiServer]:
    with GeminiServer() as s:
        yield s


def backend(server: GeminiServer, **kw: object) -> GeminiBackend:
    opts: dict = {"api_key": "test-key", "base_url": server.url, "initial_delay_s": 0.01,
                  "retry_jitter_s": 0.01, "file_poll_s": 0.01}
    opts.update(kw)
    return GeminiBackend(**opts)


def request(ds: Dataset, k: int = 2) -> LabelRequest:
    comps = ensure_composites(ds, "rice_ball")
    refs = []
    for r in ("trial_0", "trial_1")[:k]:
        h = ds.load("rice_ball", r).human_annotation
        refs.append(Reference(video_ref(r, comps[r]), h.t_grasp_s, h.t_deform_s))
    return LabelRequest("rice_ball", video_ref("trial_2", comps["trial_2"]), tuple(refs))


def test_inline_request_sends_videos_in_order_with_fps_times_and_schema(
        ds: Dataset, server: GeminiServer) -> None:
    req = request(ds)
    result = backend(server).label(req)
    assert result.label is not None and result.label.t_grasp_s == 1.3
    assert result.reply.input_tokens == 1000 and result.reply.finish_reason == "STOP"
    (call,) = server.calls(":generateContent")
    assert call.path == f"/v1beta/models/{DEFAULT_MODEL}:generateContent"
    assert call.headers["x-goog-api-key"] == "test-key"
    body = call.proto_json()
    (content,) = body["contents"]
    assert content["role"] == "user"
    parts = content["parts"]
    videos = [p for p in parts if "inlineData" in p]
    expected = [req.references[0].video, req.references[1].video, req.target]
    assert [_b64(v["inlineData"]["data"]) for v in videos] == [
        v.path.read_bytes() for v in expected]
    assert all(v["inlineData"]["mimeType"] == "video/mp4" for v in videos)
    assert [v["videoMetadata"]["fps"] for v in videos] == [v.fps for v in expected]
    text = "\n".join(p.get("text", "") for p in parts)
    for ref in req.references:
        assert f"t_grasp = {_mmss(ref.t_grasp_s)}, t_deform = {_mmss(ref.t_deform_s)}" in text
    # the references' times come right after their video, before the target
    i_target = parts.index(videos[2])
    assert "t_deform" in parts[parts.index(videos[1]) + 1]["text"] and i_target > 5
    cfg = body["generationConfig"]
    assert "temperature" not in cfg  # Gemini 3: the API's default, as Google recommends
    assert cfg["responseMimeType"] == "application/json"
    assert call.json()["generationConfig"]["responseJsonSchema"] == LABEL_JSON_SCHEMA


def _b64(data: str) -> bytes:
    """The SDK serialises bytes as URL-safe base64 (pydantic); accept either alphabet."""
    return base64.urlsafe_b64decode(data.replace("+", "-").replace("/", "_")
                                    + "=" * (-len(data) % 4))


def _mmss(t: float) -> str:
    from graspstate.video import format_mmss
    return format_mmss(t, 2)


@pytest.mark.parametrize(("limit_of", "uploads"), [
    (lambda raw: (4 * raw) // 3 + 8, 0),  # the base64 body fits: inline
    (lambda raw: raw + 8, 2),             # the raw files would fit, their base64 does not
])
def test_auto_upload_weighs_the_base64_body(ds: Dataset, server: GeminiServer,
                                            monkeypatch: pytest.MonkeyPatch,
                                            limit_of: object, uploads: int) -> None:
    req = request(ds, k=1)
    raw = req.target.path.stat().st_size + req.references[0].video.path.stat().st_size
    monkeypatch.setattr(gemini, "INLINE_LIMIT_BYTES", limit_of(raw))  # type: ignore[operator]
    assert backend(server, upload="auto").label(req).label is not None
    starts = [c for c in server.calls("/upload/v1beta/files")
              if c.headers.get("x-goog-upload-command") == "start"]
    assert len(starts) == uploads
    parts = server.calls(":generateContent")[0].proto_json()["contents"][0]["parts"]
    assert sum("inlineData" in p for p in parts) == 2 - uploads


def test_files_api_upload_waits_for_active(ds: Dataset, server: GeminiServer) -> None:
    req = request(ds, k=1)
    result = backend(server, upload="files").label(req)
    assert result.label is not None
    starts = [c for c in server.calls("/upload/v1beta/files")
              if c.headers.get("x-goog-upload-command") == "start"]
    assert len(starts) == 2
    assert starts[0].headers["x-goog-upload-protocol"] == "resumable"
    assert starts[0].headers["x-goog-upload-header-content-type"] == "video/mp4"
    uploaded = {f["data"] for f in server.state.files.values()}
    assert uploaded == {req.target.path.read_bytes(), req.references[0].video.path.read_bytes()}
    assert len(server.calls("/v1beta/files/")) >= 4          # polled until ACTIVE
    parts = server.calls(":generateContent")[0].proto_json()["contents"][0]["parts"]
    uris = [p["fileData"]["fileUri"] for p in parts if "fileData" in p]
    assert len(uris) == 2 and all("/v1beta/files/" in u for u in uris)
    assert all("inlineData" not in p for p in parts)


def test_429_then_success_is_retried_by_the_sdk(ds: Dataset, server: GeminiServer) -> None:
    server.script(Reply(status=429), Reply(status=503))
    result = backend(server).label(request(ds))
    assert result.label is not None
    assert len(server.calls(":generateContent")) == 3


def test_persistent_503_is_a_backend_error(ds: Dataset, server: GeminiServer) -> None:
    server.script(*[Reply(status=503)] * 3)
    with pytest.raises(BackendError, match="503"):
        backend(server, attempts=3).label(request(ds))
    assert len(server.calls(":generateContent")) == 3


def test_timeout_is_a_backend_error(ds: Dataset, server: GeminiServer) -> None:
    server.script(Reply(delay_s=3.0))
    with pytest.raises(BackendError, match=r"(?i)timeout|timed out") as err:
        backend(server, timeout_s=0.5, attempts=1).label(request(ds))
    assert not isinstance(err.value, UnreachableError)  # it did connect


@pytest.mark.parametrize("upload", ["inline", "files"])
def test_a_refused_connection_is_unreachable_and_names_the_server_and_the_cause(
        ds: Dataset, upload: str) -> None:
    url = closed_port_url()
    b = GeminiBackend(api_key="test-key", base_url=url, attempts=1, upload=upload)
    with pytest.raises(UnreachableError, match=re.escape(url) + ".*(?i:connection refused)"):
        b.label(request(ds))


def test_runner_feeds_invalid_answers_back_then_records_failure(
        ds: Dataset, server: GeminiServer) -> None:
    bad_json = Reply(text='{"reasoning": "r", "t_grasp": "00:01')
    out_of_range = Reply(text=json.dumps({"reasoning": "r", "t_grasp": "00:01.0",
                                          "t_deform": "09:59.0"}))
    truncated = Reply(text='{"reasoning": "long', finish="MAX_TOKENS")
    server.script(bad_json, out_of_range, truncated)
    summary = label_dataset(ds, backend(server), shots=2, objects=["rice_ball"])
    # two targets; the first three answers (whichever target got them) were rejected
    assert summary.requests == len(server.calls(":generateContent"))
    failed_or_retried = [c.proto_json()["contents"] for c in server.calls(":generateContent")]
    retries = [c for c in failed_or_retried if len(c) > 1]
    assert retries, "a rejected answer must be sent back"
    turn = retries[0]
    assert [c["role"] for c in turn[:3]] == ["user", "model", "user"]
    assert "rejected" in turn[2]["parts"][0]["text"]
    labelled = {t.trial_id: t.annotations for t in ds.trials("rice_ball") if not
                t.human_annotation}
    n_ok = sum(1 for a in labelled.values() if a)
    assert n_ok + len(summary.failures) == 2
    for f in summary.failures:
        assert f["reason"]
        assert not labelled[f["trial_id"]]                 # never an invalid label


def test_label_twice_sends_zero_requests_the_second_time(ds: Dataset,
                                                         server: GeminiServer) -> None:
    first = label_dataset(ds, backend(server), shots=2)
    assert first.labelled == 3 and first.requests == 3
    n = len(server.calls(":generateContent"))
    # drop the labels: the rerun must replay from the cache, not ask again
    for t in ds.trials():
        if t.human_annotation is None:
            p = ds.trial_dir(t.object, t.trial_id) / "annotations.json"
            doc = json.loads(p.read_text())
            doc["annotations"] = []
            p.write_text(json.dumps(doc))
    second = label_dataset(ds, backend(server), shots=2)
    assert second.labelled == 3 and second.requests == 0 and second.cache_hits == 3
    assert len(server.calls(":generateContent")) == n


def test_missing_key_is_reported(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("GEMINI_API_KEY", raising=False)
    with pytest.raises(BackendError, match="GEMINI_API_KEY"):
        GeminiBackend()


def test_files_api_uploads_each_video_once_across_concurrent_requests(
        ds: Dataset, server: GeminiServer) -> None:
    summary = label_dataset(ds, backend(server, upload="files"), shots=2, concurrency=3)
    assert summary.labelled == 3
    starts = [c for c in server.calls("/upload/v1beta/files")
              if c.headers.get("x-goog-upload-command") == "start"]
    # 2 references per object (2 objects) + 3 targets, each uploaded once
    assert len(starts) == 2 * 2 + 3


def test_evaluate_sg_through_gemini_sends_each_distinct_request_once(
        ds: Dataset, server: GeminiServer) -> None:
    from graspstate.evaluation.sg import evaluate_sg

    result = evaluate_sg(ds, backend(server), shots=(0, 2), objects=["paper_cup"])
    # k=0: the 4 targets are the same request in every fold; k=2: 4 folds x 2 targets
    assert result["requests"] == 4 + 8 == len(server.calls(":generateContent"))
    cell = result["per_object"]["paper_cup"]["2"]
    assert cell["targets_per_fold"] == 2 and cell["failed"] == 0
    again = evaluate_sg(ds, backend(server), shots=(0, 2), objects=["paper_cup"])
    assert again["requests"] == 0 and again["per_object"] == result["per_object"]


class _FailedProcessingServer(GeminiServer):
    """The Files API reports the upload as FAILED instead of ACTIVE."""

    def _file(self, fid: str, state: str) -> dict:
        doc = super()._file(fid, state)
        if state == "ACTIVE":
            doc.update(state="FAILED", error={"code": 3, "message": "unsupported video"})
        return doc


class _CancelledUploadServer(GeminiServer):
    """The resumable upload ends without being finalised."""

    def handle(self, h: object, req: object) -> None:
        if "upload_id=" in req.path:  # type: ignore[attr-defined]
            h.send_json(200, {}, {"X-Goog-Upload-Status": "cancelled"})  # type: ignore[attr-defined]
            return
        super().handle(h, req)


@pytest.mark.parametrize(("server_class", "reason"), [
    (_FailedProcessingServer, "could not process .*unsupported video"),
    (_CancelledUploadServer, "upload of .* failed"),
])
def test_a_failed_file_upload_is_a_backend_error(ds: Dataset, server_class: type,
                                                 reason: str) -> None:
    with server_class() as s:
        with pytest.raises(BackendError, match=reason):
            backend(s, upload="files").label(request(ds, k=0))
        assert not s.calls(":generateContent")


def test_another_server_or_api_version_shares_no_cached_answer_or_label(
        ds: Dataset, server: GeminiServer, monkeypatch: pytest.MonkeyPatch) -> None:
    from graspstate.supervisor.cache import cache_key
    from graspstate.supervisor.runner import source_of

    monkeypatch.delenv("GOOGLE_GEMINI_BASE_URL", raising=False)
    req = request(ds, k=1)
    here = backend(server)
    with GeminiServer() as other:
        there = backend(other)
        assert cache_key(here, req) != cache_key(there, req)
        assert source_of(here) != source_of(there)
        assert source_of(here) == f"supervisor:gemini:{DEFAULT_MODEL}@{server.url}"
    v1 = backend(server, api_version="v1")
    assert cache_key(here, req) != cache_key(v1, req)
    # Google's own endpoint keeps the plain source (and the keys of earlier runs)
    google = GeminiBackend(api_key="k")
    assert google.endpoint is None and source_of(google) == f"supervisor:gemini:{DEFAULT_MODEL}"
    assert google.cache_identity() == {"temperature": None, "max_output_tokens": None}
    assert GeminiBackend(api_key="k", base_url="https://generativelanguage.googleapis.com/"
                         ).endpoint is None


def test_an_empty_answer_is_sent_back_as_a_turn_the_api_accepts(ds: Dataset,
                                                               server: GeminiServer) -> None:
    # The real API refuses {"text": ""} (an unset data oneof) with 400 INVALID_ARGUMENT: the
    # retry after an empty answer must not carry it, or the trial can never be labelled (the
    # empty answer is cached, so every rerun would send the same refused request).
    server.script(Reply(text=""))
    summary = label_dataset(ds, backend(server), shots=1, objects=["rice_ball"])
    assert summary.labelled == 2 and not summary.failures, summary.failures
    (retry,) = [c.proto_json()["contents"] for c in server.calls(":generateContent")
                if len(c.proto_json()["contents"]) > 1]
    assert [c["role"] for c in retry] == ["user", "model", "user"]
    assert retry[1]["parts"][0]["text"].strip()
    assert "empty" in retry[2]["parts"][0]["text"]


@pytest.mark.parametrize(("reply", "reason"), [
    (Reply(blocked="PROHIBITED_CONTENT"), r"refused .*prompt blocked \(PROHIBITED_CONTENT\)"),
    (Reply(text="", finish="SAFETY"), r"no answer \(finish reason SAFETY\)"),
])
def test_a_blocked_prompt_or_a_safety_stop_is_named_in_the_reason(
        ds: Dataset, server: GeminiServer, reply: Reply, reason: str) -> None:
    server.script(reply)
    result = backend(server).label(request(ds, k=0))
    assert result.label is None
    assert re.search(reason, result.error or ""), result.error


@pytest.mark.parametrize(("model", "option", "sent"), [
    (DEFAULT_MODEL, None, None),          # Gemini 3: not sent (the API's default 1.0)
    ("models/gemini-3-flash", None, None),
    ("gemini-2.5-pro", None, 0.0),        # earlier models: greedy, as before
    (DEFAULT_MODEL, 0.0, 0.0),            # an explicit value is sent as given
    ("gemini-2.5-pro", 0.7, 0.7),
])
def test_temperature_is_the_models_recommended_one_unless_given(
        ds: Dataset, server: GeminiServer, model: str, option: float | None,
        sent: float | None) -> None:
    b = backend(server, model=model, temperature=option)
    assert b.label(request(ds, k=0)).label is not None
    (call,) = server.calls(":generateContent")
    assert call.proto_json()["generationConfig"].get("temperature") == sent
    assert b.cache_identity()["temperature"] == sent  # another value, another cached answer
    with pytest.raises(ValueError, match=r"temperature must be in \[0, 2\]"):
        backend(server, temperature=float("nan"))


def test_a_query_string_in_the_base_url_is_sent_with_every_request(
        ds: Dataset, server: GeminiServer) -> None:
    """A gateway key in --base-url (``...?key=abc``): the SDK keeps the query after its own
    path, and the key stays out of the source and the cache key."""
    from graspstate.supervisor.cache import cache_key

    b = backend(server, base_url=server.url + "/?gateway_key=abc")
    assert b.label(request(ds, k=0)).label is not None
    (call,) = server.calls(":generateContent")
    assert call.path == f"/v1beta/models/{DEFAULT_MODEL}:generateContent?gateway_key=abc"
    plain = backend(server)
    assert b.endpoint == plain.endpoint                       # the key is not in the source
    assert cache_key(b, request(ds, k=0)) == cache_key(plain, request(ds, k=0))


# ------------------------------------------------------------------ quota 429 (RetryInfo)
# The SDK's HttpRetryOptions retry a 429 with their own exponential backoff and ignore the
# RetryInfo ``retryDelay`` of a quota error; the backend waits that delay (through its
# ``sleep``, recorded here) once the SDK has given up. ``attempts=2``: each SDK call is two
# HTTP requests, so the SDK's retries are exercised too.
QUOTA_LOGGER = "graspstate.supervisor.backends.gemini"
JITTER_S = 0.01  # backend()'s retry_jitter_s


def quota_backend(server: GeminiServer, **kw: object) -> tuple[GeminiBackend, list[float]]:
    b = backend(server, attempts=2, **kw)
    sleeps: list[float] = []
    b.sleep = sleeps.append  # the quota waits, recorded instead of slept
    return b, sleeps


@pytest.mark.parametrize(("retry_delay", "seconds"), [("2s", 2.0), ("0.250s", 0.25)])
def test_a_quota_429_waits_the_servers_retry_delay_then_succeeds(
        ds: Dataset, server: GeminiServer, caplog: pytest.LogCaptureFixture,
        retry_delay: str, seconds: float) -> None:
    # two quota waits: each after the SDK's two attempts were both refused
    server.script(*[Reply(status=429, retry_delay=retry_delay)] * 4)
    b, sleeps = quota_backend(server)
    with caplog.at_level(logging.WARNING, logger=QUOTA_LOGGER):
        result = b.label(request(ds, k=0))
    assert result.label is not None and result.label.t_grasp_s == 1.3
    assert len(server.calls(":generateContent")) == 5
    assert len(sleeps) == 2
    assert all(seconds <= s <= seconds + JITTER_S for s in sleeps), sleeps
    waits = [r.getMessage() for r in caplog.records if r.name == QUOTA_LOGGER]
    assert len(waits) == 2 and all("quota" in w for w in waits), waits
    assert "quota wait 1 of 3" in waits[0] and "quota wait 2 of 3" in waits[1]
    assert f"waiting {sleeps[0]:.2f} s" in waits[0]


def test_a_retry_delay_above_the_cap_is_not_waited_for(ds: Dataset,
                                                       server: GeminiServer) -> None:
    server.script(*[Reply(status=429, retry_delay="300s")] * 2)
    b, sleeps = quota_backend(server)
    with pytest.raises(BackendError, match=r"quota exceeded \(429 RESOURCE_EXHAUSTED\).* "
                                           r"asks for 300 s, more than the 120 s"):
        b.label(request(ds, k=0))
    assert sleeps == []
    assert len(server.calls(":generateContent")) == 2


@pytest.mark.parametrize("waits", [None, 1, 0])  # None: the default, 3
def test_a_quota_429_after_the_last_wait_is_a_backend_error_counting_the_waits(
        ds: Dataset, server: GeminiServer, waits: int | None) -> None:
    n = 3 if waits is None else waits
    server.script(*[Reply(status=429, retry_delay="2s")] * (2 * (n + 1) + 2))
    b, sleeps = quota_backend(server, **({} if waits is None else {"quota_waits": waits}))
    with pytest.raises(BackendError, match=rf"quota exceeded \(429 RESOURCE_EXHAUSTED\).* "
                                           rf"after {n} quota wait\(s\)"):
        b.label(request(ds, k=0))
    assert len(sleeps) == n
    assert all(2.0 <= s <= 2.0 + JITTER_S for s in sleeps), sleeps
    assert len(server.calls(":generateContent")) == 2 * (n + 1)


@pytest.mark.parametrize("retry_delay", ["", "soon", "37", "-2s"])
def test_a_429_without_a_valid_retry_delay_fails_as_before(
        ds: Dataset, server: GeminiServer, retry_delay: str) -> None:
    server.script(*[Reply(status=429, retry_delay=retry_delay)] * 2)
    b, sleeps = quota_backend(server)
    with pytest.raises(BackendError, match=r"^Gemini API error 429: scripted error$"):
        b.label(request(ds, k=0))
    assert sleeps == []
    assert len(server.calls(":generateContent")) == 2


class _FilesQuotaServer(GeminiServer):
    """The Files API answers its first ``n`` requests to ``step`` ("start": the resumable
    upload's start, "get": the state poll) with a quota 429 asking for 2 s."""

    def __init__(self, step: str, n: int) -> None:
        super().__init__()
        self.step, self.left = step, n

    def handle(self, h: object, req: object) -> None:
        path: str = req.path  # type: ignore[attr-defined]
        hit = (path.startswith("/v1beta/files/") if self.step == "get" else
               path == "/upload/v1beta/files"
               and req.headers.get("x-goog-upload-command") == "start")  # type: ignore[attr-defined]
        if hit and self.left > 0:
            self.left -= 1
            h.send_json(429, gemini_error(429, "files quota", "2s"))  # type: ignore[attr-defined]
            return
        super().handle(h, req)


@pytest.mark.parametrize("step", ["start", "get"])
def test_a_quota_429_on_the_files_api_is_waited_for_too(ds: Dataset, step: str) -> None:
    with _FilesQuotaServer(step, 2) as s:
        b, sleeps = quota_backend(s, upload="files")
        assert b.label(request(ds, k=0)).label is not None
        assert len(sleeps) == 1 and 2.0 <= sleeps[0] <= 2.0 + JITTER_S
        assert len(s.calls(":generateContent")) == 1
    with _FilesQuotaServer(step, 100) as s:
        b, sleeps = quota_backend(s, upload="files", quota_waits=1)
        with pytest.raises(BackendError, match=r"quota exceeded .* on the Files API .* "
                                               r"after 1 quota wait\(s\)"):
            b.label(request(ds, k=0))
        assert len(sleeps) == 1 and not s.calls(":generateContent")
