"""Local HTTP servers that speak the real Gemini and OpenAI wire protocols.

The SDKs send HTTP through ``httpx2``, which request-mocking libraries do not intercept, so
the tests run real servers on 127.0.0.1 (port 0) in a thread and assert what arrived.

- :class:`GeminiServer`: ``POST /v1beta/models/{model}:generateContent``; the resumable
  upload ``POST /upload/v1beta/files`` (start, then ``upload, finalize`` on the returned
  ``X-Goog-Upload-URL``) and ``GET /v1beta/files/{id}`` (``PROCESSING`` once, then ``ACTIVE``).
  As the real API, it refuses (400 ``INVALID_ARGUMENT``) a part without data: proto3 JSON
  reads ``{"text": ""}`` as an unset ``data`` oneof. An empty answer comes as a candidate
  without ``content`` (as for a ``SAFETY`` stop); ``Reply.blocked`` answers with
  ``promptFeedback.blockReason`` and no candidate. An error reply has the API's body
  (:func:`gemini_error`): ``RESOURCE_EXHAUSTED`` for 429, ``UNAVAILABLE`` otherwise, and,
  with ``Reply.retry_delay``, a ``google.rpc.RetryInfo`` detail carrying that ``retryDelay``.
- :class:`OpenAIServer`: ``POST /v1/chat/completions``; ``Reply.refusal`` answers with
  ``message.refusal`` and ``content: null`` (a structured-output refusal).

Each generation call takes the next scripted :class:`Reply` (status, answer text, finish
reason, delay); when the script is empty, ``default`` answers. Every request is recorded.
"""

from __future__ import annotations

import json
import socket
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any
from urllib.parse import urlparse

VALID_ANSWER = json.dumps({"reasoning": "fingers touch at 1.3 s; dents at 3.3 s",
                           "t_grasp": "00:01.3", "t_deform": "00:03.3"})


def closed_port_url() -> str:
    """``http://127.0.0.1:<port>`` with nothing listening (a port the system just handed out
    and took back): a connection to it is refused."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    return f"http://127.0.0.1:{port}"


@dataclass
class Reply:
    status: int = 200
    text: str = VALID_ANSWER
    finish: str = ""        # "" -> the protocol's normal stop reason
    delay_s: float = 0.0
    error_message: str = "scripted error"
    blocked: str = ""       # Gemini: promptFeedback.blockReason, no candidate
    refusal: str = ""       # OpenAI: message.refusal, content null
    retry_delay: str = ""   # Gemini error: RetryInfo.retryDelay ("37s"), none when ""


@dataclass
class Recorded:
    method: str
    path: str
    headers: dict[str, str]
    body: bytes

    def json(self) -> Any:
        return json.loads(self.body)

    def proto_json(self) -> Any:
        """The body with field names in lowerCamelCase, as a proto3 JSON parser reads it
        (it accepts both spellings; the SDK sends some nested names in snake_case)."""
        return camel_keys(self.json())


def camel_keys(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {_camel(k): camel_keys(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [camel_keys(v) for v in obj]
    return obj


def _camel(name: str) -> str:
    head, *rest = name.split("_")
    return head + "".join(w[:1].upper() + w[1:] for w in rest)


@dataclass
class _State:
    script: deque[Reply] = field(default_factory=deque)
    default: Callable[[Recorded], Reply] = field(default=lambda req: Reply())
    requests: list[Recorded] = field(default_factory=list)
    files: dict[str, dict[str, Any]] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)


class _Server:
    """Base: a ThreadingHTTPServer on 127.0.0.1:0 in a daemon thread (context manager)."""

    def __init__(self, default_delay_s: float = 0.0) -> None:
        self.state = _State()
        self.default_delay_s = default_delay_s
        self.state.default = lambda req: Reply(delay_s=self.default_delay_s)
        handler = self._handler_class()
        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), handler)
        self.httpd.daemon_threads = True
        self.httpd.owner = self  # type: ignore[attr-defined]
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def port(self) -> int:
        return int(self.httpd.server_address[1])

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def script(self, *replies: Reply) -> None:
        with self.state.lock:
            self.state.script.extend(replies)

    def next_reply(self, req: Recorded) -> Reply:
        with self.state.lock:
            if self.state.script:
                return self.state.script.popleft()
        return self.state.default(req)

    def calls(self, path_part: str) -> list[Recorded]:
        with self.state.lock:
            return [r for r in self.state.requests if path_part in r.path]

    def __enter__(self) -> _Server:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()

    def _handler_class(self) -> type[BaseHTTPRequestHandler]:
        owner = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args: object) -> None:
                pass

            def _record(self) -> Recorded:
                n = int(self.headers.get("Content-Length") or 0)
                body = self.rfile.read(n) if n else b""
                rec = Recorded(self.command, self.path, {k.lower(): v for k, v in
                                                         self.headers.items()}, body)
                with owner.state.lock:
                    owner.state.requests.append(rec)
                return rec

            def send_json(self, status: int, obj: Any,
                          headers: dict[str, str] | None = None) -> None:
                data = json.dumps(obj).encode()
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(data)))
                    for k, v in (headers or {}).items():
                        self.send_header(k, v)
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up (timeout test)

            def do_POST(self) -> None:
                owner.handle(self, self._record())

            def do_GET(self) -> None:
                owner.handle(self, self._record())

        return Handler

    def handle(self, h: Any, req: Recorded) -> None:
        raise NotImplementedError


def gemini_error(status: int, message: str = "scripted error",
                 retry_delay: str = "") -> dict[str, Any]:
    """A Gemini error body. A 429 is ``RESOURCE_EXHAUSTED`` with, as the real API sends for
    a quota, a ``QuotaFailure`` detail and, when ``retry_delay`` is given, a ``RetryInfo``
    detail with that ``retryDelay`` (a protobuf Duration in JSON: "37s", "1.5s")."""
    err: dict[str, Any] = {"code": status, "message": message,
                           "status": "RESOURCE_EXHAUSTED" if status == 429 else "UNAVAILABLE"}
    details: list[dict[str, Any]] = []
    if status == 429:
        details.append({"@type": "type.googleapis.com/google.rpc.QuotaFailure",
                        "violations": [{"quotaMetric": "generativelanguage.googleapis.com/"
                                        "generate_content_free_tier_requests",
                                        "quotaId": "GenerateRequestsPerMinutePerProjectPerModel"}]})
    if retry_delay:
        details.append({"@type": "type.googleapis.com/google.rpc.RetryInfo",
                        "retryDelay": retry_delay})
    if details:
        err["details"] = details
    return {"error": err}


_PART_DATA = ("text", "inlineData", "inline_data", "fileData", "file_data", "functionCall",
              "function_call", "functionResponse", "function_response")


def _parts_without_data(body: Any) -> str:
    """The real API's message for parts whose ``data`` oneof is unset ("" when none)."""
    out = []
    for i, content in enumerate(body.get("contents", [])):
        for j, part in enumerate(content.get("parts", [])):
            if not any(part.get(k) not in (None, "", {}) for k in _PART_DATA):
                out.append(f"* GenerateContentRequest.contents[{i}].parts[{j}].data: required "
                           "oneof field 'data' must have one initialized field\n")
    return "".join(out)


class GeminiServer(_Server):
    def handle(self, h: Any, req: Recorded) -> None:
        path = urlparse(req.path).path
        if req.method == "POST" and path.endswith(":generateContent"):
            model = path.split("/models/", 1)[1].split(":", 1)[0]
            invalid = _parts_without_data(req.json())
            if invalid:
                h.send_json(400, {"error": {"code": 400, "message": invalid,
                                            "status": "INVALID_ARGUMENT"}})
                return
            r = self.next_reply(req)
            time.sleep(r.delay_s)
            if r.status != 200:
                h.send_json(r.status, gemini_error(r.status, r.error_message, r.retry_delay))
                return
            usage = {"promptTokenCount": 1000, "candidatesTokenCount": 25,
                     "totalTokenCount": 1025}
            if r.blocked:
                h.send_json(200, {"promptFeedback": {"blockReason": r.blocked},
                                  "usageMetadata": usage, "modelVersion": model})
                return
            cand: dict[str, Any] = {"finishReason": r.finish or "STOP", "index": 0}
            if r.text:
                cand["content"] = {"role": "model", "parts": [{"text": r.text}]}
            h.send_json(200, {"candidates": [cand], "usageMetadata": usage,
                              "modelVersion": model, "responseId": uuid.uuid4().hex})
        elif req.method == "POST" and path == "/upload/v1beta/files":
            command = req.headers.get("x-goog-upload-command", "")
            if command == "start":
                upload_id = uuid.uuid4().hex[:12]
                meta = json.loads(req.body or b"{}").get("file", {})
                with self.state.lock:
                    self.state.files[upload_id] = {"meta": meta, "data": b"", "gets": 0}
                h.send_json(200, {}, {"X-Goog-Upload-URL":
                                      f"{self.url}/upload/v1beta/files?upload_id={upload_id}",
                                      "X-Goog-Upload-Status": "active"})
                return
            upload_id = req.path.split("upload_id=", 1)[1]
            with self.state.lock:
                entry = self.state.files[upload_id]
                entry["data"] += req.body
            final = "finalize" in command
            h.send_json(200, {"file": self._file(upload_id, "PROCESSING")} if final else {},
                        {"X-Goog-Upload-Status": "final" if final else "active"})
        elif req.method == "GET" and path.startswith("/v1beta/files/"):
            fid = path.rsplit("/", 1)[1]
            with self.state.lock:
                entry = self.state.files.get(fid)
                if entry is not None:
                    entry["gets"] += 1
            if entry is None:
                h.send_json(404, {"error": {"code": 404, "message": "no such file",
                                            "status": "NOT_FOUND"}})
                return
            h.send_json(200, self._file(fid, "ACTIVE" if entry["gets"] >= 2 else "PROCESSING"))
        else:
            h.send_json(404, {"error": {"code": 404, "message": f"no route {path}",
                                        "status": "NOT_FOUND"}})

    def _file(self, fid: str, state: str) -> dict[str, Any]:
        entry = self.state.files[fid]
        return {"name": f"files/{fid}", "uri": f"{self.url}/v1beta/files/{fid}",
                "mimeType": entry["meta"].get("mimeType", "video/mp4"),
                "sizeBytes": str(len(entry["data"])), "state": state}


class OpenAIServer(_Server):
    def handle(self, h: Any, req: Recorded) -> None:
        path = urlparse(req.path).path
        if req.method != "POST" or path != "/v1/chat/completions":
            h.send_json(404, {"error": {"message": f"no route {path}", "type": "not_found"}})
            return
        body = req.json()
        r = self.next_reply(req)
        time.sleep(r.delay_s)
        if r.status != 200:
            h.send_json(r.status, {"error": {"message": r.error_message, "type": "server_error",
                                             "code": str(r.status)}},
                        {"retry-after-ms": "20"})
            return
        h.send_json(200, {
            "id": "chatcmpl-" + uuid.uuid4().hex[:8], "object": "chat.completion",
            "created": int(time.time()), "model": body.get("model", "?"),
            "choices": [{"index": 0, "message": {
                "role": "assistant", "content": None if r.refusal else r.text,
                "refusal": r.refusal or None}, "finish_reason": r.finish or "stop"}],
            "usage": {"prompt_tokens": 900, "completion_tokens": 30, "total_tokens": 930}})
