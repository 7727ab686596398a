"""Ctrl-C while a run's record is being built or saved: held until the record is complete.

The first Ctrl-C of a ramp stops it (the controller holds the last command and keeps the
record). A second one, pressed while that record is turned into a trial (encoding the camera
video can take seconds) or written to the runs dataset, used to abort both and lose the run.
:func:`sigint_held` holds SIGINT for such a block; the caller then stops as asked, with the
record kept: :class:`RecordedInterrupt` carries the finished result out of
:meth:`~graspstate.control.force_adjuster.ForceAdjuster.run`.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any


class RecordedInterrupt(KeyboardInterrupt):
    """Ctrl-C came while the run's record was being built; ``result`` is complete."""

    def __init__(self, result: Any) -> None:
        super().__init__("Ctrl-C while the run's record was built (held until it was "
                         "complete)")
        self.result = result


class Held:
    """What :func:`sigint_held` saw: ``bool(held)`` is True if a Ctrl-C came."""

    def __init__(self) -> None:
        self.count = 0

    def __bool__(self) -> bool:
        return self.count > 0


@contextlib.contextmanager
def sigint_held() -> Iterator[Held]:
    """Hold SIGINT inside the block; the yielded :class:`Held` says whether one came.

    The previous handler is restored on exit; a held Ctrl-C is *not* delivered: the caller
    acts on it (raise KeyboardInterrupt, stop). Signal handlers belong to the main thread;
    elsewhere, or when SIGINT is ignored or not handled from Python, the block runs as is.
    """
    held = Held()
    previous = signal.getsignal(signal.SIGINT)
    if (previous is None or previous is signal.SIG_IGN
            or threading.current_thread() is not threading.main_thread()):
        yield held
        return

    def on_sigint(signum: int, frame: Any) -> None:
        held.count += 1

    signal.signal(signal.SIGINT, on_sigint)
    try:
        yield held
    finally:
        signal.signal(signal.SIGINT, previous)


__all__ = ["Held", "RecordedInterrupt", "sigint_held"]
