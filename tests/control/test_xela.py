"""XELA websocket client against a local server speaking xela_server's JSON stream."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from graspstate.control.adapters.xela import (
    XelaWebsocketSensor,
    decode_hex_triples,
    frame_to_fingertips,
    parse_message,
)
from graspstate.control.faults import SensorFault, SensorTimeout
from graspstate.robot import TactileSensor

from .xela_fake_server import FakeXelaServer, encode_frame, greeting


def _counts(rng: np.random.Generator) -> np.ndarray:
    return rng.integers(0, 0x10000, size=(16, 3))


def test_greeting_is_not_a_frame() -> None:
    assert parse_message(greeting()) is None
    assert parse_message(b'{"message": "Welcome"}') is None


def test_parse_frame_matches_independent_encoding() -> None:
    rng = np.random.default_rng(1)
    left, right = _counts(rng), _counts(rng)
    frame = parse_message(encode_frame(42, {1: left, 2: right}, t=12.5))
    assert frame is not None
    assert frame.seq == 42 and frame.time_s == 12.5
    np.testing.assert_array_equal(frame.sensors[1].counts, left)
    np.testing.assert_array_equal(frame.sensors[2].counts, right)
    assert frame.sensors[1].model == "XR1944"
    np.testing.assert_array_equal(frame_to_fingertips(frame, (2, 1)), np.stack([right, left]))


def test_hex_decoding_by_hand() -> None:
    data = ",".join(["0000", "FFFF", "7e3a"] * 16)
    out = decode_hex_triples(data, 16)
    assert out.shape == (16, 3)
    assert out[0].tolist() == [0.0, 65535.0, 0x7E3A]


def test_integer_list_variant() -> None:
    ints = list(range(48))
    frame = parse_message({"message": 3, "1": {"integer": ints, "taxels": 16, "model": "m"}})
    assert frame is not None
    np.testing.assert_array_equal(frame.sensors[1].counts.ravel(), ints)


@pytest.mark.parametrize("bad", [
    "not json",
    json.dumps({"time": 1.0}),
    json.dumps({"message": 1}),
    json.dumps({"message": 1, "1": {"data": "00,11", "taxels": 16}}),
    json.dumps({"message": 1, "1": {"data": ",".join(["ZZZZ"] * 48), "taxels": 16}}),
    json.dumps({"message": -4, "1": {"data": ",".join(["0"] * 48), "taxels": 16}}),
])
def test_malformed_messages_raise(bad: str) -> None:
    with pytest.raises(SensorFault):
        parse_message(bad)


def test_missing_sensor_is_a_fault() -> None:
    frame = parse_message(encode_frame(1, {1: np.zeros((16, 3))}))
    assert frame is not None
    with pytest.raises(SensorFault, match="sensor 2 is missing"):
        frame_to_fingertips(frame, (1, 2))


def test_client_reads_stream_from_local_server() -> None:
    rng = np.random.default_rng(7)
    frames = [(_counts(rng), _counts(rng)) for _ in range(5)]
    msgs = [greeting()] + [encode_frame(i + 1, {1: a, 2: b}) for i, (a, b) in enumerate(frames)]
    with FakeXelaServer(msgs, interval_s=0.01) as server, \
            XelaWebsocketSensor(server.url, timeout_s=3.0, max_age_s=10.0) as sensor:
        assert isinstance(sensor, TactileSensor)
        first = sensor.read_frame()
        last = first
        deadline = time.monotonic() + 5
        while last.seq < 5 and time.monotonic() < deadline:
            last = sensor.read_frame(newer_than=last.seq)
        assert last.seq == 5
        reading = sensor.read()
        assert reading.shape == (2, 16, 3) and reading.dtype == np.float64
        np.testing.assert_array_equal(reading, np.stack(frames[-1]))
        assert sensor.greeting_ is not None and sensor.greeting_["message"] == "Welcome"
        assert sensor.frames_received_ == 5


def test_out_of_order_and_malformed_frames_are_dropped() -> None:
    a = np.full((16, 3), 100)
    b = np.full((16, 3), 200)
    msgs = [greeting(), encode_frame(5, {1: a, 2: a}), encode_frame(4, {1: b, 2: b}),
            "garbage", encode_frame(6, {1: b, 2: a})]
    with FakeXelaServer(msgs, interval_s=0.01) as server, \
            XelaWebsocketSensor(server.url, timeout_s=3.0, max_age_s=10.0) as sensor:
        frame = sensor.read_frame()
        while frame.seq < 6:
            frame = sensor.read_frame(newer_than=frame.seq)
        assert sensor.frames_dropped_ == 2
        np.testing.assert_array_equal(sensor.read()[0], b)


def test_stalled_stream_times_out() -> None:
    msgs = [greeting(), encode_frame(1, {1: np.zeros((16, 3)), 2: np.zeros((16, 3))})]
    with FakeXelaServer(msgs) as server, \
            XelaWebsocketSensor(server.url, timeout_s=0.3, max_age_s=0.1) as sensor:
        time.sleep(0.4)  # the single frame goes stale; the server stays connected and silent
        with pytest.raises(SensorTimeout, match="old"):
            sensor.read()


def test_no_server_times_out() -> None:
    with FakeXelaServer([]) as server:
        url = server.url
    sensor = XelaWebsocketSensor(url, timeout_s=0.3, connect_timeout_s=0.2)
    try:
        with pytest.raises(SensorTimeout, match="not connected"):
            sensor.read()
    finally:
        sensor.close()


def test_reconnects_after_server_closes() -> None:
    z = np.zeros((16, 3))
    msgs = [greeting(), encode_frame(1, {1: z, 2: z})]
    with FakeXelaServer(msgs, close_after=True) as server, \
            XelaWebsocketSensor(server.url, timeout_s=2.0, max_age_s=10.0,
                                reconnect_delay_s=0.05) as sensor:
        sensor.read()
        deadline = time.monotonic() + 5
        while server.connections < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert server.connections >= 2  # it came back, and the seq count restarted
