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
"""

from __future__ import annotations

import contextlib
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
    """One decoded frame: sequence number, server time and the readings by sensor id."""

    seq: int
    time_s: float | None
    sensors: dict[int, XelaSensorReading]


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
    arr = np.asarray(values, dtype=np.float64)
    if arr.size != 3 * n_taxels:
        raise SensorFault(f"xela frame: {arr.size} counts, expected {3 * n_taxels}")
    if np.any(arr < 0) or np.any(arr > MAX_COUNT):
        raise SensorFault("xela frame: a count is outside the uint16 range 0..65535")
    return arr.reshape(n_taxels, 3)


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


class XelaWebsocketSensor:
    """Both fingertips from ``xela_server``, implementing :class:`graspstate.robot.TactileSensor`.

    ``sensor_ids`` names the XELA sensor numbers of the (left, right) fingertips. A
    background thread receives every frame and keeps the newest; :meth:`read` returns it if
    it was received less than ``max_age_s`` ago, waiting up to ``timeout_s`` for one, and
    raises :class:`SensorTimeout` otherwise (server down, stream stalled). Frames whose
    sequence number does not increase are dropped; the count restarts after a reconnect.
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
        self._last_seq = -1
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._ws: Any = None
        self.greeting_: dict[str, Any] | None = None
        self.frames_received_ = 0
        self.frames_dropped_ = 0
        self.connected_ = False
        self.last_error_: str | None = None

    # --------------------------------------------------------------- lifecycle
    def connect(self) -> XelaWebsocketSensor:
        """Start the background reader (idempotent); returns self."""
        if self._thread is None or not self._thread.is_alive():
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="xela-ws", daemon=True)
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
    def read_frame(self, *, newer_than: int | None = None) -> XelaFrame:
        """The newest fresh frame (with ``seq > newer_than`` if given), or SensorTimeout."""
        self.connect()
        deadline = self._monotonic() + self.timeout_s

        def ready() -> bool:
            if self._latest is None:
                return False
            if self._monotonic() - self._latest_at > self.max_age_s:
                return False
            return newer_than is None or self._latest.seq > newer_than

        with self._cond:
            while not ready():
                remaining = deadline - self._monotonic()
                if remaining <= 0:
                    raise SensorTimeout(self._timeout_reason())
                self._cond.wait(timeout=min(remaining, 0.05))
            assert self._latest is not None
            return self._latest

    def read(self) -> np.ndarray:
        """(2, 16, 3) raw counts of the (left, right) fingertips from the newest frame."""
        return frame_to_fingertips(self.read_frame(), self.sensor_ids)

    def _timeout_reason(self) -> str:
        if not self.connected_:
            why = f"not connected to {self.url}"
            return f"{why} ({self.last_error_})" if self.last_error_ else why
        if self._latest is None:
            return f"no frame from {self.url} within {self.timeout_s:g} s"
        age = self._monotonic() - self._latest_at
        return f"newest frame from {self.url} is {age:.3f} s old (max {self.max_age_s:g} s)"

    # ------------------------------------------------------------------ thread
    def _run(self) -> None:
        from websockets.exceptions import ConnectionClosed, WebSocketException
        from websockets.sync.client import connect

        while not self._stop.is_set():
            try:
                with connect(self.url, open_timeout=self.connect_timeout_s,
                             max_size=None) as ws:
                    self._ws = ws
                    with self._cond:
                        self.connected_ = True
                        self._last_seq = -1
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
                return
            self._last_seq = frame.seq
            self._latest = frame
            self._latest_at = self._monotonic()
            self.frames_received_ += 1
            self._cond.notify_all()


__all__ = ["DEFAULT_URL", "XelaFrame", "XelaSensorReading", "XelaWebsocketSensor",
           "decode_hex_triples", "frame_to_fingertips", "parse_message"]
