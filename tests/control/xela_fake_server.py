"""A local stand-in for XELA's ``xela_server``: the same websocket JSON stream on 127.0.0.1.

Encodes frames on its own (``format(v, "04X")``), independently of the client's decoder, the
way the XELA suite does: a ``"Welcome"`` greeting, then one JSON object per sweep with the
sequence number in ``"message"`` and one digit-keyed entry per sensor whose ``"data"`` is
comma-separated 4-digit hex x, y, z counts for each taxel.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Sequence

import numpy as np
from websockets.exceptions import ConnectionClosed
from websockets.sync.server import serve


def encode_frame(seq: int, counts_by_sensor: dict[int, np.ndarray], *, model: str = "XR1944",
                 t: float | None = None) -> str:
    doc: dict[str, object] = {"message": seq, "time": time.time() if t is None else t,
                              "sensors": len(counts_by_sensor)}
    for sid, counts in counts_by_sensor.items():
        flat = [int(v) for v in np.asarray(counts).reshape(-1)]
        doc[str(sid)] = {"data": ",".join(format(v, "04X") for v in flat),
                         "sensor": str(sid), "taxels": len(flat) // 3, "model": model,
                         "calibrated": None}
    return json.dumps(doc)


def greeting(n_sensors: int = 2) -> str:
    return json.dumps({"message": "Welcome", "time": time.time(), "sensors": n_sensors})


class FakeXelaServer:
    """Serve ``messages`` (greeting first) to each client, ``interval_s`` apart.

    After the list is exhausted the server keeps the connection open and silent (a stalled
    stream) unless ``close_after`` is set, in which case it closes it (server went away).
    ``hold_at=i`` makes the first connection wait for :meth:`release` before it sends
    ``messages[i]`` (or, with ``i == len(messages)``, before it goes on after the last one).
    ``then`` is served to every later connection instead of ``messages``: a restarted
    ``xela_server``, which numbers its frames from 1 again.
    """

    def __init__(self, messages: Sequence[str], *, interval_s: float = 0.005,
                 close_after: bool = False, repeat_last: bool = False,
                 hold_at: int | None = None, then: Sequence[str] | None = None) -> None:
        self.messages = list(messages)
        self.interval_s = interval_s
        self.close_after = close_after
        self.repeat_last = repeat_last
        self.hold_at = hold_at
        self.then = None if then is None else list(then)
        self.connections = 0
        self._released = threading.Event()
        self._stop = threading.Event()
        self._server = serve(self._handler, "127.0.0.1", 0)
        self.port = self._server.socket.getsockname()[1]
        self.url = f"ws://127.0.0.1:{self.port}"
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    def __enter__(self) -> FakeXelaServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._server.shutdown()
        self._thread.join(timeout=5)

    def release(self) -> None:
        """Let a connection held at ``hold_at`` go on."""
        self._released.set()

    def _hold(self, i: int, first: bool) -> bool:
        """Wait at ``hold_at``; False when the server is shutting down meanwhile."""
        if not first or i != self.hold_at:
            return True
        while not self._released.wait(0.02):
            if self._stop.is_set():
                return False
        return True

    def _handler(self, ws) -> None:
        self.connections += 1
        first = self.connections == 1
        messages = self.messages if first or self.then is None else self.then
        try:
            for i, msg in enumerate(messages):
                if self._stop.is_set() or not self._hold(i, first):
                    return
                ws.send(msg)
                time.sleep(self.interval_s)
            if not self._hold(len(messages), first) or self.close_after:
                return
            seq = 10_000
            while not self._stop.is_set():
                if self.repeat_last:
                    doc = json.loads(messages[-1])
                    seq += 1
                    doc["message"] = seq
                    ws.send(json.dumps(doc))
                time.sleep(self.interval_s)
        except ConnectionClosed:
            return
