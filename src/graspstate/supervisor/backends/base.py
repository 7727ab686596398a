"""One interface for every supervisor backend: ``label(request) -> LabelResult``.

A backend turns a :class:`~graspstate.supervisor.prompt.LabelRequest` into one reply (raw
text, model id, token usage, finish reason) through :meth:`Backend.generate`; ``label``
parses it against the schema. Retries with feedback, caching and storage are the runner's.
Transport failures that survive the SDK's own retries raise :class:`BackendError`
(:class:`UnreachableError` when no connection could be made at all).
"""

from __future__ import annotations

import socket
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from typing import Any
from urllib.parse import urlsplit

from graspstate.supervisor.prompt import LabelRequest
from graspstate.supervisor.schema import LabelError, ParsedLabel, parse_label

TRUNCATED_REASONS = {"MAX_TOKENS", "length"}
NORMAL_STOPS = {"", "STOP", "stop"}


def base_url_problem(url: str) -> str | None:
    """Why ``url`` cannot be a server's base URL (it must be ``http://`` or ``https://``
    with a host, and a port in 1..65535 if it names one), or None when it can."""
    parts = urlsplit(url.strip())
    if parts.scheme.lower() not in ("http", "https"):
        return "must be an http:// or https:// URL, e.g. http://127.0.0.1:8000/v1"
    if not parts.hostname:
        return "names no host; give e.g. http://127.0.0.1:8000/v1"
    try:
        port = parts.port
    except ValueError:
        return "has an invalid port (a number in 1..65535)"
    if port == 0:
        return "has an invalid port (a number in 1..65535)"
    return None


class BackendError(RuntimeError):
    """The service could not be reached or refused the request after retries."""


class UnreachableError(BackendError):
    """No connection to the server could be made (refused, unknown host:
    :func:`is_connect_failure`), after the SDK's retries; a timeout, a connection dropped
    after the request was sent, or an HTTP error status is a plain :class:`BackendError`.
    The runner stops sending when the server has not answered once in the run."""


def _causes(exc: BaseException) -> list[BaseException]:
    """``exc`` and the chain of causes under it (``__cause__``, else ``__context__``)."""
    out: list[BaseException] = []
    node: BaseException | None = exc
    while node is not None and all(node is not e for e in out):
        out.append(node)
        node = node.__cause__ or node.__context__
    return out


def is_connect_failure(exc: BaseException) -> bool:
    """No connection could be made: a refused connection, an unknown host, or the HTTP
    client's connect-phase error (httpx/httpx2 ``ConnectError``) somewhere in the cause
    chain. A connection dropped after the request was sent, or a timeout, is not one."""
    for e in _causes(exc):
        if isinstance(e, ConnectionRefusedError | socket.gaierror):
            return True
        if any(c.__name__ == "ConnectError" and c.__module__.split(".")[0] in
               ("httpx", "httpx2", "httpcore") for c in type(e).__mro__):
            return True
    return False


def innermost_reason(exc: BaseException) -> str:
    """The text of the deepest cause under ``exc`` (``[Errno 111] Connection refused`` under
    the SDK's bare "Connection error."), or ``exc``'s own text when no cause says more."""
    text = str(exc) or type(exc).__name__
    for cause in _causes(exc)[1:]:
        if str(cause):
            text = str(cause)
    return text


@dataclass(frozen=True)
class BackendReply:
    """One reply. ``refusal`` says why the service gave no answer when it said so (an OpenAI
    structured-output refusal, a Gemini prompt blocked by its filters); else ""."""

    text: str
    model: str
    input_tokens: int = 0
    output_tokens: int = 0
    finish_reason: str = ""
    refusal: str = ""

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> BackendReply:
        return cls(str(obj["text"]), str(obj["model"]), int(obj.get("input_tokens", 0)),
                   int(obj.get("output_tokens", 0)), str(obj.get("finish_reason", "")),
                   str(obj.get("refusal") or ""))


@dataclass(frozen=True)
class LabelResult:
    reply: BackendReply
    label: ParsedLabel | None
    error: str | None


def check_reply(reply: BackendReply, duration_s: float) -> LabelResult:
    """Parse a reply; a truncated output (finish reason MAX_TOKENS / length) is an error, and
    so is a refusal or an empty answer with an unusual finish reason (SAFETY, ...), named."""
    if reply.finish_reason in TRUNCATED_REASONS:
        return LabelResult(reply, None, f"the output was cut off (finish reason "
                                        f"{reply.finish_reason}); keep the reasoning short")
    if reply.refusal:
        return LabelResult(reply, None, f"the model refused to answer: {reply.refusal}")
    if not reply.text.strip() and reply.finish_reason not in NORMAL_STOPS:
        return LabelResult(reply, None, f"the model gave no answer (finish reason "
                                        f"{reply.finish_reason}); return the JSON object")
    try:
        return LabelResult(reply, parse_label(reply.text, duration_s), None)
    except LabelError as exc:
        return LabelResult(reply, None, str(exc))


class Backend(ABC):
    """A supervisor: ``name`` (e.g. "gemini"), ``model`` and ``generate``.

    ``endpoint``, when set, is the server that answers (normalised URL): two servers serving
    the same model name are different supervisors, in the cache and in the annotation source.
    """

    name: str = ""
    model: str = ""
    endpoint: str | None = None

    @abstractmethod
    def generate(self, request: LabelRequest) -> BackendReply:
        """Send one request; return the model's reply."""

    def cache_identity(self) -> dict[str, Any]:
        """Options that change the reply, for the cache key (besides name and model)."""
        return {}

    def label(self, request: LabelRequest) -> LabelResult:
        return check_reply(self.generate(request), request.duration_s)
