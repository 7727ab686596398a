"""Every test in this folder: no simulated gripper is ever commanded above 1.4 N."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from graspstate.sim.rig import SimRobot

from .fakes import SpringObject

MAX_FORCE_N = 1.4


@pytest.fixture(autouse=True)
def never_above_the_maximum(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[float]]:
    commands: list[float] = []
    for cls in (SimRobot, SpringObject):
        original = cls.apply_force

        def recording(self, newtons: float, _original=original) -> None:
            commands.append(float(newtons))
            _original(self, newtons)

        monkeypatch.setattr(cls, "apply_force", recording)
    yield commands
    assert all(c <= MAX_FORCE_N + 1e-9 for c in commands), max(commands)
