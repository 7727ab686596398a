"""Any OpenAI-compatible chat server through the official ``openai`` SDK.

Works with OpenAI, vLLM, Ollama, LM Studio and llama.cpp's server: one ``POST
/v1/chat/completions`` per attempt. Each video becomes frames sampled every ``1/frame_fps``
seconds (at most ``max_frames`` per video, evenly thinned), each frame an ``image_url``
JPEG data URI preceded by a text part ``frame <i> t=<MM:SS.s>``; or, with
``video="video_url"``, one ``video_url`` data URI per video for servers that take video
(vLLM). Only the sampled frames are converted and kept (:func:`graspstate.video.read_frames_at`)
and the content parts of at most ``frame_cache_videos`` videos are memoised (most recently
used), so memory does not grow with video length or dataset size. Output is constrained with
``response_format`` ``json_schema`` (strict), at ``temperature=0`` (not sent to OpenAI's
reasoning models, o-series and gpt-5, which accept only their default; see
:func:`default_temperature`, and ``temperature=`` overrides); a structured-output
refusal (``message.refusal``) is the reply's ``refusal``. Transport retries are the SDK's
``max_retries`` (429, 408, 409, 5xx and timeouts, with backoff); what survives them becomes
:class:`BackendError`. Without a key (``api_key`` or ``OPENAI_API_KEY``) the backend refuses
api.openai.com at once (a local server needs none).

The server's ``base_url`` (normalised by :func:`normalise_base_url`: lower-case scheme and
host, no credentials, no default port, no trailing slash, no query string or fragment) is the
backend's ``endpoint``: it is in the response-cache key and in the annotation source
``supervisor:openai:<model>@<base_url>``, so two servers serving one model name never share
cached answers or labels. What the normalisation drops (a ``user:password@`` or a
``?api_key=...`` some gateways take) never reaches a label or the cache. A query string in
``base_url`` (or ``OPENAI_BASE_URL``), e.g. a gateway key or Azure's ``?api-version=...``, is
sent with every request as the SDK's ``default_query`` (the SDK would otherwise append the
route after it, ``/v1?k=v/chat/completions``). A base URL that is not ``http(s)://`` with a
host (:func:`base_url_problem`), or a ``timeout_s`` that is not a finite number > 0, is a
``ValueError`` at construction, not a connection error on every request.
"""

from __future__ import annotations

import base64
import io
import math
import os
import re
import threading
from typing import Any
from urllib.parse import parse_qsl, urlsplit, urlunsplit

import numpy as np
import openai
from PIL import Image

from graspstate.data.camera import read_frame_times
from graspstate.supervisor.backends.base import (
    Backend,
    BackendError,
    BackendReply,
    UnreachableError,
    base_url_problem,
    innermost_reason,
    is_connect_failure,
)
from graspstate.supervisor.prompt import LabelRequest, TextPart, VideoPart, VideoRef
from graspstate.supervisor.schema import LABEL_JSON_SCHEMA
from graspstate.video import format_mmss, read_frames_at

DEFAULT_MODEL = "gpt-4o"
SCHEMA_NAME = "grasp_label"
FRAME_CACHE_VIDEOS = 16  # videos whose content parts stay in memory (a few MB each)
_DEFAULT_PORTS = {"http": 80, "https": 443}
OPENAI_API_URL = "https://api.openai.com/v1"


def normalise_base_url(url: str) -> str:
    """``HTTP://User:pw@Host:80/v1/?api_key=k#x`` -> ``http://host/v1``: what identifies the
    server, without credentials (user, password, query string, fragment)."""
    parts = urlsplit(url.strip())
    scheme = parts.scheme.lower()
    host = (parts.hostname or "").lower()
    if ":" in host:  # IPv6
        host = f"[{host}]"
    port = parts.port
    netloc = host if port is None or _DEFAULT_PORTS.get(scheme) == port else f"{host}:{port}"
    return urlunsplit((scheme, netloc, parts.path.rstrip("/"), "", ""))


def split_query(url: str) -> tuple[str, dict[str, str]]:
    """``http://h/v1?api-version=2024-06-01#x`` -> (``http://h/v1``, ``{"api-version":
    "2024-06-01"}``): the URL without query or fragment, and the query's parameters (the
    last of repeated names)."""
    parts = urlsplit(url.strip())
    query = dict(parse_qsl(parts.query, keep_blank_values=True))
    return urlunsplit((parts.scheme, parts.netloc, parts.path, "", "")), query


def sample_times(times: np.ndarray, fps: float, max_frames: int) -> np.ndarray:
    """Indices of the frames nearest to a ``1/fps`` grid over ``times`` (the last always in),
    thinned evenly to at most ``max_frames``."""
    if times.size == 0:
        return np.zeros(0, dtype=np.int64)
    grid = np.arange(times[0], times[-1] + 1e-9, 1.0 / fps)
    idx = np.unique(np.r_[np.abs(times[None, :] - grid[:, None]).argmin(axis=1),
                          times.size - 1])
    if idx.size > max_frames:
        idx = idx[np.unique(np.linspace(0, idx.size - 1, max_frames).round().astype(np.int64))]
    return idx


def jpeg_data_uri(frame: np.ndarray, quality: int = 85) -> str:
    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="JPEG", quality=quality)
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def default_temperature(model: str) -> float | None:
    """The sampling temperature to send for ``model``: None (not sent) for OpenAI's
    reasoning models (``o1``, ``o3``, ``o4-mini``, ``gpt-5``...), which refuse any other
    value than their default; 0 for the rest."""
    name = model.rsplit("/", 1)[-1].lower()
    return None if re.match(r"o\d|gpt-5", name) else 0.0


class OpenAIChatBackend(Backend):
    name = "openai"

    def __init__(self, model: str = DEFAULT_MODEL, *, api_key: str | None = None,
                 base_url: str | None = None, video: str = "frames", frame_fps: float = 2.0,
                 max_frames: int = 48, jpeg_quality: int = 85, timeout_s: float = 600.0,
                 max_retries: int = 4, max_completion_tokens: int | None = None,
                 frame_cache_videos: int = FRAME_CACHE_VIDEOS,
                 temperature: float | None = None) -> None:
        if temperature is not None and not (math.isfinite(temperature)
                                            and 0.0 <= temperature <= 2.0):
            raise ValueError(f"temperature must be in [0, 2], not {temperature!r}")
        if video not in ("frames", "video_url"):
            raise ValueError(f"video must be frames or video_url, not {video!r}")
        if frame_fps <= 0 or max_frames < 1:
            raise ValueError("frame_fps must be > 0 and max_frames >= 1")
        if frame_cache_videos < 1:
            raise ValueError(f"frame_cache_videos must be >= 1, not {frame_cache_videos!r}")
        if not (isinstance(timeout_s, int | float) and math.isfinite(timeout_s)
                and timeout_s > 0):
            raise ValueError(f"timeout must be a number of seconds > 0, not {timeout_s!r}")
        self.model = model
        #: what is sent (None: nothing, the model's default)
        self.temperature = default_temperature(model) if temperature is None \
            else float(temperature)
        self.video = video
        self.frame_fps = frame_fps
        self.max_frames = max_frames
        self.jpeg_quality = jpeg_quality
        self.max_completion_tokens = max_completion_tokens
        key = api_key or os.environ.get("OPENAI_API_KEY")
        url = base_url if base_url is not None else os.environ.get("OPENAI_BASE_URL")
        query: dict[str, str] = {}
        if url:
            problem = base_url_problem(url)
            if problem is not None:
                name = "base_url" if base_url is not None else "OPENAI_BASE_URL"
                raise ValueError(f"{name} {url!r} {problem}")
            url, query = split_query(url)
        self.client = openai.OpenAI(api_key=key or "not-needed",  # local servers need none
                                    base_url=url or None, timeout=timeout_s,
                                    max_retries=max_retries, default_query=query or None)
        # the SDK's resolved URL: base_url, else OPENAI_BASE_URL, else api.openai.com
        self.endpoint = normalise_base_url(str(self.client.base_url))
        if not key and self.endpoint == OPENAI_API_URL:
            raise BackendError("no OpenAI API key: set OPENAI_API_KEY or pass --api-key (a "
                               "local server given with --base-url needs none)")
        self.frame_cache_videos = frame_cache_videos
        self._frames: dict[str, list[dict[str, Any]]] = {}
        self._lock = threading.Lock()

    def cache_identity(self) -> dict[str, Any]:
        return {"base_url": self.endpoint, "video": self.video, "frame_fps": self.frame_fps,
                "max_frames": self.max_frames, "jpeg_quality": self.jpeg_quality,
                "temperature": self.temperature,
                "max_completion_tokens": self.max_completion_tokens}

    def video_content(self, video: VideoRef) -> list[dict[str, Any]]:
        """Content parts for one video (memoised by content hash, most recent kept)."""
        with self._lock:
            hit = self._frames.pop(video.sha256, None)
            if hit is not None:
                self._frames[video.sha256] = hit  # now the most recent
        if hit is not None:
            return hit
        if self.video == "video_url":
            uri = "data:video/mp4;base64," + base64.b64encode(video.path.read_bytes()).decode()
            parts: list[dict[str, Any]] = [{"type": "video_url", "video_url": {"url": uri}}]
        else:
            times = read_frame_times(video.path, decode_check=False)  # decoded just below
            idx = [int(i) for i in sample_times(times, self.frame_fps, self.max_frames)]
            parts = []
            for i, (_, frame) in zip(idx, read_frames_at(video.path, idx), strict=True):
                parts.append({"type": "text",
                              "text": f"frame {i} t={format_mmss(float(times[i]))}"})
                parts.append({"type": "image_url", "image_url": {
                    "url": jpeg_data_uri(frame, self.jpeg_quality)}})
        with self._lock:
            self._frames[video.sha256] = parts
            while len(self._frames) > self.frame_cache_videos:
                self._frames.pop(next(iter(self._frames)))
        return parts

    def messages(self, request: LabelRequest) -> list[dict[str, Any]]:
        content: list[dict[str, Any]] = []
        for part in request.parts():
            if isinstance(part, TextPart):
                content.append({"type": "text", "text": part.text})
            elif isinstance(part, VideoPart):
                content.extend(self.video_content(part.video))
        out: list[dict[str, Any]] = [{"role": "user", "content": content}]
        for answer, reason in request.feedback:
            out.append({"role": "assistant", "content": answer})
            out.append({"role": "user", "content": request.retry_text(reason)})
        return out

    def generate(self, request: LabelRequest) -> BackendReply:
        extra: dict[str, Any] = {}
        if self.max_completion_tokens is not None:
            extra["max_completion_tokens"] = self.max_completion_tokens
        if self.temperature is not None:
            extra["temperature"] = self.temperature
        try:
            resp = self.client.chat.completions.create(
                model=self.model, messages=self.messages(request),
                response_format={"type": "json_schema", "json_schema": {
                    "name": SCHEMA_NAME, "schema": LABEL_JSON_SCHEMA, "strict": True}},
                **extra)
        except openai.APIStatusError as exc:
            raise BackendError(f"OpenAI-compatible server error {exc.status_code}: "
                               f"{exc.message}") from exc
        except openai.APITimeoutError as exc:  # connected, but no reply in time
            raise BackendError(f"the OpenAI-compatible server did not answer in time: "
                               f"{exc}") from exc
        except openai.APIConnectionError as exc:  # also a connection dropped mid-request
            if is_connect_failure(exc):
                raise UnreachableError(f"cannot reach the OpenAI-compatible server at "
                                       f"{self.endpoint}: {innermost_reason(exc)}") from exc
            raise BackendError(f"the connection to the OpenAI-compatible server at "
                               f"{self.endpoint} failed: {innermost_reason(exc)}") from exc
        if not resp.choices:
            return BackendReply("", resp.model or self.model, 0, 0, "no_choices")
        choice = resp.choices[0]
        usage = resp.usage
        return BackendReply(text=choice.message.content or "", model=resp.model or self.model,
                            input_tokens=int(usage.prompt_tokens or 0) if usage else 0,
                            output_tokens=int(usage.completion_tokens or 0) if usage else 0,
                            finish_reason=str(choice.finish_reason or ""),
                            refusal=getattr(choice.message, "refusal", None) or "")
