"""XELA uSkin fingertips read from the ``xela_server`` websocket stream (TactileSensor).

The XELA software suite's ``xela_server`` (default ``ws://127.0.0.1:5000``) pushes one JSON
text message per sensor sweep. The first message after connecting is a greeting whose
``"message"`` field is the string ``"Welcome"``; every following message is a frame::

    {"message": 786,                  # frame sequence number (int, increasing)
     "time": 1619157045.6195483,      # server time (s)
     "sensors": 2,                    # number of sensor entries
     "1": {"data": "7E3A,8012,9C40,...",  # 16 taxels x (x, y, z), 4-digit hex (uint16)
           "sensor": "1", "taxels": 16, "model": "XR1944",
           "calibrated": null},       # or a list of 3 * taxels forces (N) when enabled
     "2": {...}}

Sensor entries are the keys made of digits. ``data`` holds ``3 * taxels`` comma-separated
hexadecimal numbers, the raw counts x1, y1, z1, x2, ... in XELA taxel order (taxel 1 top
left, row by row). Newer servers may also (or instead) send ``"integer"``: the same counts
as a JSON list of ints, which is used when ``data`` is absent.

:func:`parse_message` is the pure decoder; :class:`XelaWebsocketSensor` keeps a background
connection, always holds the newest frame, reconnects when the server goes away, and raises
:class:`graspstate.control.faults.SensorTimeout` from :meth:`~XelaWebsocketSensor.read` when
no fresh frame is available, so the controller can stop safely.

Which frame :meth:`~XelaWebsocketSensor.read` returns (the controller calls it
``samples_per_step`` times per force step and judges the step on the last sample):

- a *new* frame: one received after the frame the previous ``read()`` returned. ``read()``
  never returns the same sweep twice (also to concurrent callers: each sweep goes to one of
  them); when the stream is slower than the caller (or stalls), it waits up to ``timeout_s``
  for the next sweep and then raises ``SensorTimeout`` ("no new frame since the previous
  read within 1 s"). With ``samples_per_step >= 2`` the last sample of a step is therefore
  always a frame received after that step's force command (the step's first read returned
  after the command);
- a *fresh* frame: received at most ``max_age_s`` ago (default 0.5 s); the first ``read()``
  applies only this rule. :func:`max_age_for_step` is the bound the real-robot CLI uses,
  ``min(0.5, step_duration / 2)``: a frame received before a step's command is then too old
  to be read at the end of that step, also with one sample per step.

At XELA's usual ~100 Hz and the controller's default 10 samples per 1 s step, every read has
~10 new sweeps to choose from and returns the newest at once; nothing waits.

"Received after" is arrival order on this client, not the server's frame number:
``xela_server`` numbers frames from 1 again when restarted, so every frame carries
:attr:`XelaFrame.arrival` (a receive counter that keeps counting across reconnects) and
:attr:`XelaFrame.connection`; ``read_frame(newer_than=frame)`` compares those.
:attr:`XelaFrame.seq` stays the server's number, used only to drop frames that arrive out of
order within one connection.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from graspstate.control.faults import SensorFault, SensorTimeout

DEFAULT_URL = "ws://127.0.0.1:5000"
GREETING = "Welcome"
N_TAXELS = 16
MAX_COUNT = 0xFFFF


@dataclass(frozen=True)
class XelaSensorReading:
    """One sensor's part of a frame: raw counts (taxels, 3) and optional forces (taxels, 3)."""

    sensor_id: int
    model: str
    counts: np.ndarray
    forces: np.ndarray | None = None


@dataclass(frozen=True)
class XelaFrame:
    """One decoded frame: sequence number, server time and the readings by sensor id.

    ``seq`` is the server's frame number (restarts at 1 with the server). The client fills
    in how it arrived: ``arrival`` counts the frames this sensor object accepted, across
    reconnects (1, 2, ...; 0 for a frame straight from :func:`parse_message`),
    ``connection`` numbers the websocket connections (1 for the first) and ``received_s`` is
    the client's monotonic time of receipt.
    """

    seq: int
    time_s: float | None
    sensors: dict[int, XelaSensorReading]
    arrival: int = 0
    connection: int = 0
    received_s: float | None = None


def decode_hex_triples(data: str, n_taxels: int) -> np.ndarray:
    """``"h,h,h,..."`` with ``3 * n_taxels`` hex numbers -> counts (n_taxels, 3) float64."""
    parts = [p.strip() for p in data.split(",")]
    if parts and parts[-1] == "":  # tolerate one trailing comma
        parts = parts[:-1]
    if len(parts) != 3 * n_taxels:
        raise SensorFault(f"xela frame: 'data' has {len(parts)} values, expected "
                          f"{3 * n_taxels} (3 x {n_taxels} taxels)")
    try:
        values = [int(p, 16) for p in parts]
    except ValueError as exc:
        raise SensorFault(f"xela frame: 'data' holds a value that is not hexadecimal ({exc})") \
            from exc
    return _counts_array(values, n_taxels)


def _counts_array(values: Sequence[int], n_taxels: int) -> np.ndarray:
    if len(values) != 3 * n_taxels:
        raise SensorFault(f"xela frame: {len(values)} counts, expected {3 * n_taxels}")
    # checked on the ints: one too large for a float would raise OverflowError below
    if any(v < 0 or v > MAX_COUNT for v in values):
        raise SensorFault("xela frame: a count is outside the uint16 range 0..65535")
    return np.asarray(values, dtype=np.float64).reshape(n_taxels, 3)


def parse_message(message: str | bytes | dict[str, Any]) -> XelaFrame | None:
    """Decode one websocket message; ``None`` for the greeting. Malformed -> SensorFault."""
    if isinstance(message, bytes | bytearray):
        message = message.decode("utf-8", errors="replace")
    if isinstance(message, str):
        try:
            doc = json.loads(message)
        except json.JSONDecodeError as exc:
            raise SensorFault(f"xela message is not JSON ({exc.msg} at column {exc.colno})") \
                from exc
        except ValueError as exc:  # e.g. an integer past Python's digit limit
            raise SensorFault(f"xela message is not readable JSON ({exc})") from exc
    else:
        doc = message
    if not isinstance(doc, dict) or "message" not in doc:
        raise SensorFault("xela message has no 'message' field")
    seq = doc["message"]
    if isinstance(seq, str):
        if seq.strip().lower() == GREETING.lower():
            return None
        raise SensorFault(f"xela message: 'message' is the string {seq!r}, not a frame number")
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
        raise SensorFault(f"xela message: 'message'={seq!r} is not a frame number")
    frame_time = doc.get("time")
    time_s = float(frame_time) if isinstance(frame_time, int | float) and \
        not isinstance(frame_time, bool) and math.isfinite(frame_time) else None
    sensors: dict[int, XelaSensorReading] = {}
    for key, entry in doc.items():
        if not (isinstance(key, str) and key.isdigit()):
            continue
        sensors[int(key)] = _parse_sensor(int(key), entry)
    if not sensors:
        raise SensorFault(f"xela frame {seq}: no sensor entries")
    return XelaFrame(seq=seq, time_s=time_s, sensors=sensors)


def _parse_sensor(sensor_id: int, entry: Any) -> XelaSensorReading:
    if not isinstance(entry, dict):
        raise SensorFault(f"xela sensor {sensor_id}: entry is not an object")
    taxels = entry.get("taxels")
    if isinstance(taxels, str) and taxels.isdigit():
        taxels = int(taxels)
    if isinstance(taxels, bool) or not isinstance(taxels, int) or taxels <= 0:
        raise SensorFault(f"xela sensor {sensor_id}: 'taxels'={taxels!r} is not a positive int")
    if isinstance(entry.get("data"), str):
        counts = decode_hex_triples(entry["data"], taxels)
    elif isinstance(entry.get("integer"), list):
        ints = entry["integer"]
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in ints):
            raise SensorFault(f"xela sensor {sensor_id}: 'integer' holds a non-integer")
        counts = _counts_array(ints, taxels)
    else:
        raise SensorFault(f"xela sensor {sensor_id}: neither 'data' nor 'integer' present")
    forces = None
    calibrated = entry.get("calibrated")
    if isinstance(calibrated, list) and len(calibrated) == 3 * taxels:
        try:
            forces = np.asarray(calibrated, dtype=np.float64).reshape(taxels, 3)
        except (TypeError, ValueError):
            forces = None
    return XelaSensorReading(sensor_id=sensor_id, model=str(entry.get("model", "")),
                             counts=counts, forces=forces)


def frame_to_fingertips(frame: XelaFrame, sensor_ids: tuple[int, int]) -> np.ndarray:
    """Pick the (left, right) sensors of a frame -> (2, 16, 3) raw counts."""
    out = np.empty((2, N_TAXELS, 3), dtype=np.float64)
    for finger, sid in enumerate(sensor_ids):
        reading = frame.sensors.get(sid)
        if reading is None:
            raise SensorFault(f"xela frame {frame.seq}: sensor {sid} is missing "
                              f"(present: {sorted(frame.sensors)})")
        if reading.counts.shape != (N_TAXELS, 3):
            raise SensorFault(f"xela sensor {sid}: {reading.counts.shape[0]} taxels, a uSkin "
                              f"4x4 fingertip has {N_TAXELS}")
        out[finger] = reading.counts
    return out


def max_age_for_step(step_duration_s: float, *, ceiling_s: float = 0.5) -> float:
    """``max_age_s`` for a controller holding each force step ``step_duration_s`` seconds.

    ``min(ceiling_s, step_duration_s / 2)``: the last read of a step comes about
    ``step_duration_s`` after the step's command, so a frame received before the command is
    too old by then, whatever ``samples_per_step``. Too tight a bound only makes a read wait
    for the next sweep (up to ``timeout_s``); it never returns an old one.
    """
    if not (math.isfinite(step_duration_s) and step_duration_s > 0):
        raise ValueError(f"step_duration_s must be a finite number > 0, not {step_duration_s!r}")
    return min(float(ceiling_s), step_duration_s / 2)


class XelaWebsocketSensor:
    """Both fingertips from ``xela_server``, implementing :class:`graspstate.robot.TactileSensor`.

    ``sensor_ids`` names the XELA sensor numbers of the (left, right) fingertips. A
    background thread receives every frame and keeps the newest. :meth:`read` returns a
    frame received after the one the previous ``read()`` returned and at most ``max_age_s``
    ago, waiting up to ``timeout_s`` for one, and raises :class:`SensorTimeout` otherwise
    (server down, stream stalled); see the module doc. Within one connection, frames whose
    sequence number does not increase are dropped; the check restarts with each connection,
    since a restarted server numbers from 1 again.
    """

    def __init__(self, url: str = DEFAULT_URL, *, sensor_ids: tuple[int, int] = (1, 2),
                 timeout_s: float = 1.0, max_age_s: float = 0.5,
                 connect_timeout_s: float = 5.0, reconnect_delay_s: float = 0.2,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        self.url = url
        self.sensor_ids = (int(sensor_ids[0]), int(sensor_ids[1]))
        self.timeout_s = float(timeout_s)
        self.max_age_s = float(max_age_s)
        self.connect_timeout_s = float(connect_timeout_s)
        self.reconnect_delay_s = float(reconnect_delay_s)
        self._monotonic = monotonic
        self._cond = threading.Condition()
        self._latest: XelaFrame | None = None
        self._latest_at = -math.inf
        self._last_seq = -1  # of the current connection
        self._connection = 0
        self._arrivals = 0
        self._last_read: XelaFrame | None = None  # what read() returned last
        self._stop = threading.Event()
        self._start_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._ws: Any = None
        self.greeting_: dict[str, Any] | None = None
        self.frames_received_ = 0
        self.frames_dropped_ = 0
        self.connected_ = False
        self.last_error_: str | None = None

    # --------------------------------------------------------------- lifecycle
    def connect(self) -> XelaWebsocketSensor:
        """Start the background reader (idempotent, also from several threads); returns self."""
        with self._start_lock:  # two first reads at once start one reader, not two
            if self._thread is None or not self._thread.is_alive():
                self._stop.clear()
                self._thread = threading.Thread(target=self._run, name="xela-ws",
                                                daemon=True)
                self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        ws = self._ws
        if ws is not None:
            with contextlib.suppress(Exception):  # closing a dead socket may raise anything
                ws.close()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with self._cond:
            self.connected_ = False
            self._cond.notify_all()

    def __enter__(self) -> XelaWebsocketSensor:
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------- reading
    def read_frame(self, *, newer_than: XelaFrame | None = None) -> XelaFrame:
        """The newest frame received at most ``max_age_s`` ago, or SensorTimeout.

        With ``newer_than`` (a frame this sensor returned before), only a frame that arrived
        after it counts: arrival order on this client, so it also works across a server
        restart, which numbers frames from 1 again. Waits up to ``timeout_s``.
        """
        if newer_than is not None and not isinstance(newer_than, XelaFrame):
            raise TypeError("newer_than must be an XelaFrame returned by this sensor (frame "
                            f"numbers restart with the server), not {type(newer_than).__name__}")
        return self._await_frame(newer_than, claim=False)

    def read(self) -> np.ndarray:
        """(2, 16, 3) raw counts of the (left, right) fingertips from a new, fresh frame.

        A frame received after the one the previous ``read()`` returned (never the same
        sweep twice, also when several threads read) and at most ``max_age_s`` ago; waits up
        to ``timeout_s`` for it.
        """
        frame = self._await_frame(None, claim=True)
        return frame_to_fingertips(frame, self.sensor_ids)  # a bad frame is not read again

    def wait_for_stream(self, timeout_s: float | None = None) -> XelaFrame:
        """Connect and wait up to ``timeout_s`` (default ``connect_timeout_s``) for a first
        fresh frame, so a caller can check the stream before it moves anything.

        Returns the newest frame without taking it: the next :meth:`read` may return it.
        Raises :class:`SensorTimeout` saying why (not connected and the last connection
        error, or no frame).
        """
        wait = self.connect_timeout_s if timeout_s is None else float(timeout_s)
        if not (math.isfinite(wait) and wait > 0):
            raise ValueError(f"timeout_s must be a finite number > 0, not {timeout_s!r}")
        return self._await_frame(None, claim=False, timeout_s=wait)

    def _await_frame(self, newer_than: XelaFrame | None, *, claim: bool,
                     timeout_s: float | None = None) -> XelaFrame:
        """Wait (up to ``timeout_s``, default :attr:`timeout_s`) for a fresh frame that
        arrived after ``newer_than`` or, with ``claim``, after the frame ``read()`` returned
        last, which the frame then becomes: checked and taken under the lock, so concurrent
        ``read()`` calls never get the same frame."""
        self.connect()
        wait = self.timeout_s if timeout_s is None else timeout_s
        deadline = self._monotonic() + wait
        with self._cond:
            dropped = self.frames_dropped_
            while True:
                base = self._last_read if claim else newer_than  # another reader may claim
                after = -1 if base is None else base.arrival
                latest = self._latest
                if latest is not None and latest.arrival > after \
                        and self._monotonic() - self._latest_at <= self.max_age_s:
                    break
                remaining = deadline - self._monotonic()
                if remaining <= 0:
                    since = None if base is None else (
                        "the previous read" if base is self._last_read
                        else f"frame {base.seq} (arrival {base.arrival})")
                    raise SensorTimeout(self._timeout_reason(
                        after, since, self.frames_dropped_ - dropped, wait))
                self._cond.wait(timeout=min(remaining, 0.05))
            if claim:
                self._last_read = latest
            return latest

    def _timeout_reason(self, after: int, since: str | None, dropped: int,
                        wait: float) -> str:
        if not self.connected_:
            why = f"not connected to {self.url}"
            why = f"{why} ({self.last_error_})" if self.last_error_ else why
        elif self._latest is None:
            why = f"no frame from {self.url} within {wait:g} s"
        else:
            age = self._monotonic() - self._latest_at
            if since is not None and self._latest.arrival <= after:
                why = (f"no new frame from {self.url} since {since} within "
                       f"{wait:g} s (the stream stalled; newest frame "
                       f"{self._latest.seq} is {age:.3f} s old)")
            else:
                why = f"newest frame from {self.url} is {age:.3f} s old (max {self.max_age_s:g} s)"
        if dropped:
            why += f"; {dropped} frame(s) arrived meanwhile but were dropped ({self.last_error_})"
        return why

    # ------------------------------------------------------------------ thread
    def _run(self) -> None:
        from websockets.exceptions import ConnectionClosed, WebSocketException
        from websockets.sync.client import connect

        while not self._stop.is_set():
            try:
                with connect(self.url, open_timeout=self.connect_timeout_s,
                             max_size=None) as ws:
                    self._ws = ws
                    with self._cond:  # a new connection: the server may have restarted
                        self.connected_ = True
                        self._connection += 1
                        self._last_seq = -1  # and number its frames from 1 again
                        self.last_error_ = None
                    while not self._stop.is_set():
                        try:
                            message = ws.recv(timeout=0.1)
                        except TimeoutError:
                            continue
                        self._handle(message)
            except (ConnectionClosed, WebSocketException, OSError, TimeoutError) as exc:
                with self._cond:
                    self.last_error_ = f"{type(exc).__name__}: {exc}"
            finally:
                self._ws = None
                with self._cond:
                    self.connected_ = False
                    self._cond.notify_all()
            self._stop.wait(self.reconnect_delay_s)

    def _handle(self, message: str | bytes) -> None:
        try:
            frame = parse_message(message)
        except SensorFault as exc:
            with self._cond:
                self.frames_dropped_ += 1
                self.last_error_ = str(exc)
            return
        if frame is None:
            try:
                doc = json.loads(message)
            except (json.JSONDecodeError, TypeError):
                doc = None
            with self._cond:
                self.greeting_ = doc if isinstance(doc, dict) else None
            return
        with self._cond:
            if frame.seq <= self._last_seq:
                self.frames_dropped_ += 1
                self.last_error_ = (f"xela frame {frame.seq} dropped: out of order after frame "
                                    f"{self._last_seq} of this connection")
                return
            self._last_seq = frame.seq
            self._arrivals += 1
            now = self._monotonic()
            self._latest = dataclasses.replace(frame, arrival=self._arrivals,
                                               connection=self._connection, received_s=now)
            self._latest_at = now
            self.frames_received_ += 1
            self._cond.notify_all()


__all__ = ["DEFAULT_URL", "XelaFrame", "XelaSensorReading", "XelaWebsocketSensor",
           "decode_hex_triples", "frame_to_fingertips", "max_age_for_step", "parse_message"]
