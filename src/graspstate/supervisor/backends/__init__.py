"""Supervisor backends: ``gemini``, ``openai`` (any OpenAI-compatible server), ``heuristic``."""

from __future__ import annotations

from typing import Any

from graspstate.supervisor.backends.base import Backend

BACKENDS = ("heuristic", "gemini", "openai")


def make_backend(name: str, **options: Any) -> Backend:
    """Build a backend by name; options are the backend's constructor arguments."""
    if name == "heuristic":
        from graspstate.supervisor.backends.heuristic import HeuristicBackend
        model = options.get("model")
        return HeuristicBackend() if model is None else HeuristicBackend(model)
    if name == "gemini":
        from graspstate.supervisor.backends.gemini import GeminiBackend
        return GeminiBackend(**{k: v for k, v in options.items() if v is not None})
    if name == "openai":
        from graspstate.supervisor.backends.openai_chat import OpenAIChatBackend
        return OpenAIChatBackend(**{k: v for k, v in options.items() if v is not None})
    raise ValueError(f"unknown backend {name!r}; choose one of {list(BACKENDS)}")
