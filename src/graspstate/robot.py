"""What the controller needs from a robot, and nothing more.

Four small protocols (``typing.Protocol``, checked at run time with ``isinstance``):

- :class:`Gripper`: command a grip force and read the measured one (newtons);
- :class:`TactileSensor`: one reading of both fingertips, ``(2, 16, 3)`` raw counts
  (finger ``left``/``right`` x taxel 1..16 in XELA order x axis ``x, y, z``);
- :class:`Camera`: one RGB frame ``(H, W, 3)`` uint8 and its time in seconds on the robot's
  clock;
- :class:`Clock`: ``now()`` and ``sleep(seconds)``. A real robot uses :class:`WallClock`
  (monotonic wall time); the simulator's clock advances simulated time, so the same control
  code runs unchanged, and deterministically, against :class:`graspstate.sim.SimRobot`.

A real robot's adapter implements these; nothing here imports a robot SDK.
"""

from __future__ import annotations

import time
from typing import Protocol, runtime_checkable

import numpy as np

TACTILE_SHAPE: tuple[int, int, int] = (2, 16, 3)


@runtime_checkable
class Gripper(Protocol):
    """A two-finger gripper with force control."""

    def apply_force(self, newtons: float) -> None:
        """Command the grip force (N). Returns at once; the force settles over time."""
        ...

    def read_force(self) -> float:
        """The measured grip force (N) now (noisy and lagging the command)."""
        ...


@runtime_checkable
class TactileSensor(Protocol):
    """Two XELA uSkin 4x4 fingertips."""

    def read(self) -> np.ndarray:
        """One reading (2, 16, 3) float64 in raw counts."""
        ...


@runtime_checkable
class Camera(Protocol):
    """The hand camera."""

    def read(self) -> tuple[np.ndarray, float]:
        """One RGB frame (H, W, 3) uint8 and its time (s) on the robot's clock."""
        ...


@runtime_checkable
class Clock(Protocol):
    """The robot's time: wall time on a real robot, simulated time in the simulator."""

    def now(self) -> float:
        """Seconds on this clock (monotonic)."""
        ...

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` pass on this clock."""
        ...


class WallClock:
    """Monotonic wall time, starting at 0 when the clock is made."""

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


__all__ = ["TACTILE_SHAPE", "Camera", "Clock", "Gripper", "TactileSensor", "WallClock"]
