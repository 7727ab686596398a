"""Gemini through the official ``google-genai`` SDK.

Request: one user turn with the prompt's parts in order; each video is a ``Part`` with
``video_metadata.fps`` and either inline bytes (``inline_data``, ``video/mp4``) or, for large
requests or on demand, a Files API upload (resumable upload, then polling
``files.get`` until the file is ``ACTIVE``) referenced by ``file_data``. Retries after a
rejected answer add the model's answer (:data:`EMPTY_ANSWER` for an empty one, since the
API refuses an empty text part) and the reason as further turns. A prompt blocked by the
API's filters (``promptFeedback.blockReason``) is the reply's ``refusal``. Generation config:
``temperature`` (:func:`default_temperature`: not sent to Gemini 3 models, whose API
default 1.0 Google recommends keeping, 0 for earlier ones; ``temperature=`` overrides),
``response_mime_type="application/json"`` and ``response_json_schema``
(the label schema). Transport retries (408, 429, 5xx, timeouts) are the SDK's
``HttpRetryOptions`` (tenacity, exponential backoff with jitter: ``initial_delay_s``,
doubling, at most 60 s, ``attempts`` in all), which ignores the server's advice on when to
come back. A 429 that survives them and carries a ``google.rpc.RetryInfo`` detail (a quota:
``RESOURCE_EXHAUSTED`` with ``retryDelay``, e.g. ``"37s"``, often longer than the SDK's
whole backoff for a per-minute quota) is retried after waiting that delay plus up to
``retry_jitter_s``, at most ``quota_waits`` times per API call (generation, file upload,
file poll) and only for a delay up to ``max_quota_wait_s`` (:data:`MAX_QUOTA_WAIT_S`); each
wait is logged (warning, ``graspstate.supervisor.backends.gemini``). A longer delay, or a
429 still there after the last wait, is a :class:`BackendError` saying it is a quota error
(the delay asked, the waits made). Anything else that survives the SDK's retries (a 429
without a valid ``retryDelay`` included) becomes :class:`BackendError`, as do upload
failures. A ``base_url`` other than Google's (``--base-url`` or ``GOOGLE_GEMINI_BASE_URL``,
normalised as the OpenAI backend's) is the backend's ``endpoint``: in the cache key and in the
source ``supervisor:gemini:<model>@<base_url>``; so is an ``api_version`` other than the
default in the cache key.
"""

from __future__ import annotations

import functools
import logging
import math
import os
import re
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
from google import genai
from google.genai import errors as genai_errors
from google.genai import types

from graspstate.supervisor.backends.base import (
    Backend,
    BackendError,
    BackendReply,
    UnreachableError,
    innermost_reason,
    is_connect_failure,
)
from graspstate.supervisor.backends.openai_chat import normalise_base_url
from graspstate.supervisor.prompt import LabelRequest, TextPart, VideoPart, VideoRef
from graspstate.supervisor.schema import LABEL_JSON_SCHEMA

DEFAULT_MODEL = "gemini-3.1-pro-preview"
DEFAULT_API_VERSION = "v1beta"  # video_metadata and response_json_schema live here
DEFAULT_BASE_URL = "https://generativelanguage.googleapis.com"
# The API takes requests up to 20 MB, inline videos included as base64 (4 bytes per 3);
# the rest is left for the prompt and the JSON around it.
INLINE_LIMIT_BYTES = 18 * 1024 * 1024
MAX_FPS = 24.0
RETRY_STATUS_CODES = (408, 429, 500, 502, 503, 504)
# The API refuses a part without data, and {"text": ""} is one (proto3 reads "" as unset):
# a rejected empty answer is replayed as this text.
EMPTY_ANSWER = "(no answer)"
#: the longest RetryInfo ``retryDelay`` waited for (seconds): a longer one (a daily quota)
#: fails the call at once rather than stalling the run
MAX_QUOTA_WAIT_S = 120.0
#: quota waits per API call by default (0: none, a quota 429 fails at once)
QUOTA_WAITS = 3
RETRY_INFO_TYPE = "type.googleapis.com/google.rpc.RetryInfo"
# protobuf Duration in JSON: decimal seconds with an "s" suffix ("37s", "1.5s", "0.250s")
_DURATION = re.compile(r"(\d+(?:\.\d+)?)s")

log = logging.getLogger(__name__)
T = TypeVar("T")


def default_temperature(model: str) -> float | None:
    """The sampling temperature to send for ``model``: None (not sent, the API's default
    1.0) for the Gemini 3 family, for which Google recommends keeping the default (lower
    values can loop or degrade reasoning); 0 for earlier models."""
    name = model.rsplit("/", 1)[-1].lower()
    return None if name.startswith("gemini-3") else 0.0


def retry_delay_s(exc: genai_errors.APIError) -> float | None:
    """The ``retryDelay`` of the ``google.rpc.RetryInfo`` detail in the error's body, in
    seconds; None when there is none or it is not a protobuf Duration ("37s", "1.5s")."""
    body = exc.details
    if isinstance(body, dict) and isinstance(body.get("error"), dict):
        body = body["error"]
    details = body.get("details") if isinstance(body, dict) else None
    if not isinstance(details, list):
        return None
    for d in details:
        if isinstance(d, dict) and d.get("@type") == RETRY_INFO_TYPE:
            m = _DURATION.fullmatch(str(d.get("retryDelay", "")).strip())
            if m is not None:
                return float(m.group(1))
    return None


def inline_size(n_bytes: int) -> int:
    """Bytes a file of ``n_bytes`` takes in the request body (base64, padded)."""
    return 4 * -(-n_bytes // 3)


class GeminiBackend(Backend):
    """``upload`` is "auto" (inline unless the videos, base64-encoded, exceed
    ``INLINE_LIMIT_BYTES``),
    "inline" or "files". ``timeout_s`` is per HTTP request; ``attempts`` counts the first.
    ``quota_waits`` bounds the waits for a quota 429's ``retryDelay`` per API call (0: none),
    ``max_quota_wait_s`` the delay waited for; ``sleep`` does those waits (tests pass a
    recorder)."""

    name = "gemini"

    def __init__(self, model: str = DEFAULT_MODEL, *, api_key: str | None = None,
                 base_url: str | None = None, api_version: str = DEFAULT_API_VERSION,
                 upload: str = "auto", timeout_s: float = 600.0, attempts: int = 5,
                 initial_delay_s: float = 1.0, retry_jitter_s: float = 1.0,
                 max_output_tokens: int | None = None,
                 file_poll_s: float = 2.0, file_wait_s: float = 600.0,
                 temperature: float | None = None, quota_waits: int = QUOTA_WAITS,
                 max_quota_wait_s: float = MAX_QUOTA_WAIT_S,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if upload not in ("auto", "inline", "files"):
            raise ValueError(f"upload must be auto, inline or files, not {upload!r}")
        if temperature is not None and not (math.isfinite(temperature)
                                            and 0.0 <= temperature <= 2.0):
            raise ValueError(f"temperature must be in [0, 2], not {temperature!r}")
        if quota_waits < 0:
            raise ValueError(f"quota_waits must be >= 0, not {quota_waits!r}")
        key = api_key or os.environ.get("GEMINI_API_KEY")
        if not key:
            raise BackendError("no Gemini API key: set GEMINI_API_KEY or pass --api-key")
        self.model = model
        self.upload = upload
        #: what is sent (None: nothing, the API's default)
        self.temperature = default_temperature(model) if temperature is None \
            else float(temperature)
        # another server (a proxy, a test server) is another supervisor: in the cache key
        # and the annotation source; Google's own endpoint keeps the plain source
        url = base_url or os.environ.get("GOOGLE_GEMINI_BASE_URL")
        endpoint = normalise_base_url(url) if url else DEFAULT_BASE_URL
        self.endpoint = endpoint if endpoint != DEFAULT_BASE_URL else None
        self.api_version = api_version
        self.max_output_tokens = max_output_tokens
        self.file_poll_s = file_poll_s
        self.file_wait_s = file_wait_s
        self.quota_waits = quota_waits
        self.max_quota_wait_s = max_quota_wait_s
        self.retry_jitter_s = retry_jitter_s
        self.sleep = sleep
        # jitter only: spreads concurrent workers' retries, nothing to reproduce
        self._jitter_rng = np.random.default_rng()
        retry = types.HttpRetryOptions(attempts=attempts, initial_delay=initial_delay_s,
                                       max_delay=60.0, jitter=retry_jitter_s,
                                       http_status_codes=list(RETRY_STATUS_CODES))
        http = types.HttpOptions(base_url=base_url, api_version=api_version,
                                 timeout=int(timeout_s * 1000), retry_options=retry)
        self.client = genai.Client(api_key=key, http_options=http)
        self._files: dict[str, types.File] = {}
        self._lock = threading.Lock()

    def cache_identity(self) -> dict[str, Any]:
        out: dict[str, Any] = {"temperature": self.temperature,
                               "max_output_tokens": self.max_output_tokens}
        if self.endpoint is not None:
            out["base_url"] = self.endpoint
        if self.api_version != DEFAULT_API_VERSION:
            out["api_version"] = self.api_version
        return out

    # -------------------------------------------------------------- quota
    def _call(self, what: str, call: Callable[[], T]) -> T:
        """``call()`` (one SDK call, with the SDK's own retries), again after each quota 429
        that carries a RetryInfo ``retryDelay``: wait it (plus up to ``retry_jitter_s``) at
        most ``quota_waits`` times, each logged. Other errors, a 429 without a valid
        ``retryDelay`` included, propagate unchanged; a quota 429 that cannot or may no
        longer be waited for is a :class:`BackendError`."""
        waits = 0
        while True:
            try:
                return call()
            except genai_errors.APIError as exc:
                delay = retry_delay_s(exc) if exc.code == 429 else None
                if delay is None:
                    raise
                status = f" {exc.status}" if exc.status else ""
                quota = f"Gemini quota exceeded ({exc.code}{status}) on {what}"
                if waits >= self.quota_waits:
                    raise BackendError(f"{quota} after {waits} quota wait(s) (the quota asks "
                                       f"for another {delay:g} s): {exc.message}") from exc
                if delay > self.max_quota_wait_s:
                    raise BackendError(f"{quota}: the quota asks for {delay:g} s, more than "
                                       f"the {self.max_quota_wait_s:g} s this backend waits "
                                       f"(after {waits} quota wait(s)): {exc.message}"
                                       ) from exc
                waits += 1
                wait = delay + float(self._jitter_rng.uniform(0.0, max(self.retry_jitter_s, 0.0)))
                log.warning("%s: waiting %.2f s as the quota asks (quota wait %d of %d)",
                            quota, wait, waits, self.quota_waits)
                self.sleep(wait)

    # ------------------------------------------------------------- videos
    def _use_files(self, request: LabelRequest) -> bool:
        if self.upload != "auto":
            return self.upload == "files"
        videos = [request.target, *(r.video for r in request.references)]
        return sum(inline_size(v.path.stat().st_size) for v in videos) > INLINE_LIMIT_BYTES

    def _uploaded(self, video: VideoRef) -> types.File:
        """Upload once per content hash and wait until ACTIVE (one upload at a time, so
        concurrent requests sharing a reference do not upload it twice)."""
        with self._lock:
            done = self._files.get(video.sha256)
            if done is not None:
                return done
            try:
                f = self._call(f"the Files API upload of {video.path.name}",
                               lambda: self.client.files.upload(
                                   file=video.path,
                                   config=types.UploadFileConfig(mime_type="video/mp4")))
            except (ValueError, KeyError) as exc:  # the SDK's own upload-protocol errors
                raise BackendError(f"Files API upload of {video.path.name} failed: {exc}"
                                   ) from exc
            deadline = time.monotonic() + self.file_wait_s
            while f.state != types.FileState.ACTIVE:
                if f.state == types.FileState.FAILED:
                    why = f.error.message if f.error is not None and f.error.message \
                        else f.error
                    raise BackendError(f"Files API could not process {video.path.name}: {why}")
                if time.monotonic() > deadline:
                    raise BackendError(f"{video.path.name} not ACTIVE after "
                                       f"{self.file_wait_s} s")
                time.sleep(self.file_poll_s)
                f = self._call(f"the Files API state of {video.path.name}",
                               functools.partial(self.client.files.get, name=f.name or ""))
            self._files[video.sha256] = f
            return f

    def _video_part(self, video: VideoRef, files: bool) -> types.Part:
        meta = types.VideoMetadata(fps=min(video.fps, MAX_FPS))
        if files:
            f = self._uploaded(video)
            return types.Part(file_data=types.FileData(file_uri=f.uri, mime_type="video/mp4"),
                              video_metadata=meta)
        return types.Part(inline_data=types.Blob(data=video.path.read_bytes(),
                                                 mime_type="video/mp4"),
                          video_metadata=meta)

    def contents(self, request: LabelRequest) -> list[types.Content]:
        files = self._use_files(request)
        parts = [types.Part(text=p.text) if isinstance(p, TextPart)
                 else self._video_part(p.video, files)
                 for p in request.parts() if isinstance(p, TextPart | VideoPart)]
        out = [types.Content(role="user", parts=parts)]
        for answer, reason in request.feedback:
            out.append(types.Content(role="model", parts=[
                types.Part(text=answer if answer.strip() else EMPTY_ANSWER)]))
            out.append(types.Content(role="user",
                                     parts=[types.Part(text=request.retry_text(reason))]))
        return out

    # ------------------------------------------------------------ request
    def _unreachable(self, exc: BaseException) -> UnreachableError:
        return UnreachableError(f"cannot reach the Gemini API at "
                                f"{self.endpoint or DEFAULT_BASE_URL}: {innermost_reason(exc)}")

    def generate(self, request: LabelRequest) -> BackendReply:
        config = types.GenerateContentConfig(
            temperature=self.temperature, response_mime_type="application/json",
            response_json_schema=LABEL_JSON_SCHEMA, max_output_tokens=self.max_output_tokens)
        try:
            contents = self.contents(request)
            resp = self._call("generateContent", lambda: self.client.models.generate_content(
                model=self.model, contents=contents, config=config))
        except genai_errors.APIError as exc:
            raise BackendError(f"Gemini API error {exc.code}: {exc.message}") from exc
        except OSError as exc:
            if is_connect_failure(exc):
                raise self._unreachable(exc) from exc
            raise BackendError(f"cannot reach the Gemini API: {exc}") from exc
        except Exception as exc:  # httpx/httpx2 timeouts and connection errors
            if type(exc).__module__.split(".")[0] not in ("httpx", "httpx2"):
                raise
            if is_connect_failure(exc):
                raise self._unreachable(exc) from exc
            raise BackendError(f"Gemini request failed: {type(exc).__name__}: {exc}") from exc
        cand = resp.candidates[0] if resp.candidates else None
        finish = ""
        if cand is not None and cand.finish_reason is not None:
            finish = getattr(cand.finish_reason, "value", str(cand.finish_reason))
        text = ""
        if cand is not None and cand.content is not None and cand.content.parts:
            text = "".join(p.text for p in cand.content.parts if p.text and not p.thought)
        refusal = ""
        feedback = resp.prompt_feedback
        if cand is None and feedback is not None and feedback.block_reason is not None:
            why = getattr(feedback.block_reason, "value", str(feedback.block_reason))
            if feedback.block_reason_message:
                why += f": {feedback.block_reason_message}"
            refusal = f"prompt blocked ({why})"
        usage = resp.usage_metadata
        return BackendReply(text=text, model=resp.model_version or self.model,
                            input_tokens=int(usage.prompt_token_count or 0) if usage else 0,
                            output_tokens=int((usage.candidates_token_count or 0)
                                              + (usage.thoughts_token_count or 0))
                            if usage else 0,
                            finish_reason=finish, refusal=refusal)
