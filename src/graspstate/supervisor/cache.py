"""Persistent response cache: one JSON file per request, keyed on everything that matters.

The key is the SHA-256 of a canonical JSON of: backend name, model, backend options (for
the OpenAI backend, and the Gemini one off Google's endpoint, these include the normalised
``base_url``), prompt version, schema (and
its version), the object name, every video's content hash and fps in prompt order, the
target's force steps, the reference times, and the retry feedback so far. Same key, same request,
so a re-run answers from disk and sends nothing. Files are written atomically.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from graspstate.data.atomic import atomic_write_json
from graspstate.supervisor.backends.base import Backend, BackendReply
from graspstate.supervisor.prompt import LabelRequest
from graspstate.supervisor.schema import LABEL_JSON_SCHEMA, SCHEMA_VERSION

CACHE_FORMAT_VERSION = 1


def request_identity(backend: Backend, request: LabelRequest) -> dict[str, Any]:
    return {
        "backend": backend.name,
        "model": backend.model,
        "options": backend.cache_identity(),
        "prompt_version": request.prompt_version,
        "schema_version": SCHEMA_VERSION,
        "schema": LABEL_JSON_SCHEMA,
        "object": request.object,
        "target": {"sha256": request.target.sha256, "fps": request.target.fps,
                   "force_steps_N": list(request.target.force_steps_N)},
        "references": [{"sha256": r.video.sha256, "fps": r.video.fps,
                        "t_grasp_s": round(r.t_grasp_s, 6), "t_deform_s": round(r.t_deform_s, 6)}
                       for r in request.references],
        "feedback": [list(f) for f in request.feedback],
    }


def cache_key(backend: Backend, request: LabelRequest) -> str:
    blob = json.dumps(request_identity(backend, request), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


class ResponseCache:
    """``root/<key[:2]>/<key>.json`` holding the reply and the identity it answers."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    def _path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.json"

    def get(self, key: str) -> BackendReply | None:
        path = self._path(key)
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            return None
        if doc.get("format_version") != CACHE_FORMAT_VERSION:
            return None
        return BackendReply.from_json(doc["reply"])

    def put(self, key: str, reply: BackendReply, identity: dict[str, Any]) -> None:
        atomic_write_json(self._path(key), {"format_version": CACHE_FORMAT_VERSION,
                                            "identity": identity, "reply": reply.to_json()})
