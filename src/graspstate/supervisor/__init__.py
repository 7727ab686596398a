"""The Supervisor Generator (paper §III-B): few-shot labelling of grasp videos.

Entry points: :func:`label_dataset` (label a dataset's unannotated trials) and
:func:`make_backend` (``"heuristic"``, ``"gemini"`` or ``"openai"``); the evaluation is
:func:`graspstate.evaluation.sg.evaluate_sg`. See ``docs/supervisor.md``.
"""

from graspstate.supervisor.backends import BACKENDS, make_backend
from graspstate.supervisor.prompt import PROMPT_VERSION
from graspstate.supervisor.runner import RunSummary, label_dataset

__all__ = ["BACKENDS", "PROMPT_VERSION", "RunSummary", "label_dataset", "make_backend"]
