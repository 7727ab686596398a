"""XELA websocket client against a local server speaking xela_server's JSON stream."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

from graspstate.control.adapters.xela import (
    XelaWebsocketSensor,
    decode_hex_triples,
    frame_to_fingertips,
    max_age_for_step,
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
    # a hex count too large for a float (was OverflowError, which ended the reader thread)
    json.dumps({"message": 1, "1": {"data": ",".join(["F" * 400] * 48), "taxels": 16}}),
    # an integer past Python's digit limit (was ValueError from json, the same)
    '{"message": 1, "1": {"integer": [' + ",".join(["1" * 5000] * 48) + '], "taxels": 16}}',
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
            last = sensor.read_frame(newer_than=last)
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
            frame = sensor.read_frame(newer_than=frame)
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


def _frame(seq: int, value: int) -> str:
    return encode_frame(seq, {1: np.full((16, 3), value), 2: np.full((16, 3), value + 1)})


def test_newer_than_is_arrival_order_across_a_server_restart() -> None:
    # xela_server ran for a while (frames 500, 501), went away and came back numbering from
    # 1 again: frame 1 of the restarted server is newer than frame 501 of the old one
    before = [greeting(), _frame(500, 100), _frame(501, 100)]
    restarted = [greeting(), _frame(1, 200), _frame(2, 200)]
    with FakeXelaServer(before, interval_s=0.01, close_after=True, hold_at=len(before),
                        then=restarted) as server, \
            XelaWebsocketSensor(server.url, timeout_s=1.5, max_age_s=10.0,
                                reconnect_delay_s=0.05) as sensor:
        old = sensor.read_frame()
        while old.seq < 501:
            old = sensor.read_frame(newer_than=old)
        assert old.connection == 1 and old.sensors[1].counts[0, 0] == 100
        server.release()  # the server goes away; the client reconnects to the restarted one
        new = sensor.read_frame(newer_than=old)
        assert new.sensors[1].counts[0, 0] == 200 and new.seq < old.seq
        assert new.arrival > old.arrival and new.connection >= 2
        while new.seq < 2:  # the out-of-order check restarted with the connection
            new = sensor.read_frame(newer_than=new)
        assert sensor.frames_dropped_ == 0


def test_read_frame_refuses_a_frame_number_as_newer_than() -> None:
    sensor = XelaWebsocketSensor("ws://127.0.0.1:9")
    with pytest.raises(TypeError, match="frame numbers restart with the server"):
        sensor.read_frame(newer_than=501)  # type: ignore[arg-type]


def test_read_never_returns_the_same_frame_twice() -> None:
    # step k-1's last sample is frame 1; then the stream stalls over step k's command: step
    # k's reads must wait for the next sweep (frame 2), not hand frame 1 out again
    msgs = [greeting(), _frame(1, 100), _frame(2, 200)]
    with FakeXelaServer(msgs, interval_s=0.01, hold_at=2) as server, \
            XelaWebsocketSensor(server.url, timeout_s=0.5, max_age_s=10.0) as sensor:
        assert sensor.read()[0, 0, 0] == 100
        resume = threading.Timer(0.2, server.release)
        resume.start()
        try:
            t0 = time.monotonic()
            assert sensor.read()[0, 0, 0] == 200  # waited for the stream to resume
            assert time.monotonic() - t0 > 0.1
        finally:
            resume.cancel()
        with pytest.raises(SensorTimeout,
                           match=r"no new frame .* since the previous read within 0\.5 s"):
            sensor.read()  # stalled for good: frame 2 is fresh by age but was read already
        assert sensor.read_frame().seq == 2  # read_frame() alone still gives the newest


def test_max_age_for_step_rejects_a_frame_from_before_the_command() -> None:
    assert max_age_for_step(1.0) == 0.5 and max_age_for_step(0.2) == pytest.approx(0.1)
    with pytest.raises(ValueError):
        max_age_for_step(0.0)
    # one sample per 0.2 s step: frame 2 arrived just before step k's command, then the
    # stream stalled; at the end of step k frame 2 is new but 0.2 s old -> not step k's
    offset = [0.0]
    msgs = [greeting(), _frame(1, 100), _frame(2, 200)]
    with FakeXelaServer(msgs, interval_s=0.01, hold_at=2) as server, \
            XelaWebsocketSensor(server.url, timeout_s=0.3, max_age_s=max_age_for_step(0.2),
                                monotonic=lambda: time.monotonic() + offset[0]) as sensor:
        assert sensor.read()[0, 0, 0] == 100
        server.release()
        frame = sensor.read_frame()
        while frame.seq < 2:  # frame 2 is in
            frame = sensor.read_frame(newer_than=frame)
        offset[0] += 0.2  # the step's duration passes, no new sweep
        with pytest.raises(SensorTimeout, match=r"s old \(max 0\.1 s\)"):
            sensor.read()


def test_concurrent_reads_never_hand_out_the_same_frame() -> None:
    # two threads read at once (e.g. the controller and a live monitor) while one sweep
    # arrives: read()'s "never the same sweep twice" holds across callers, so one of them
    # gets frame 1 and the other waits for a newer sweep (none comes: it times out)
    msgs = [greeting(), _frame(1, 100)]
    with FakeXelaServer(msgs, interval_s=0.01, hold_at=1) as server, \
            XelaWebsocketSensor(server.url, timeout_s=0.6, max_age_s=10.0) as sensor:
        results: list[object] = []
        go = threading.Barrier(3)

        def reader() -> None:
            go.wait()
            try:
                results.append(float(sensor.read()[0, 0, 0]))
            except SensorTimeout as exc:
                results.append(str(exc))

        threads = [threading.Thread(target=reader) for _ in range(2)]
        for th in threads:
            th.start()
        go.wait()
        time.sleep(0.1)  # both readers are waiting for the first sweep
        server.release()
        for th in threads:
            th.join(timeout=3)
        assert len(results) == 2 and results.count(100.0) == 1, results
        (other,) = [r for r in results if r != 100.0]
        assert "no new frame" in str(other) and "since the previous read" in str(other)
        assert sensor.read_frame().seq == 1


def test_concurrent_connects_start_one_reader(monkeypatch: pytest.MonkeyPatch) -> None:
    # two threads' first read() both call connect(): one background reader, one connection
    import types

    from graspstate.control.adapters import xela

    class SlowStart(threading.Thread):
        def start(self) -> None:
            time.sleep(0.05)  # the window between "no reader yet" and "reader running"
            super().start()

    monkeypatch.setattr(xela, "threading", types.SimpleNamespace(
        Thread=SlowStart, Condition=threading.Condition, Event=threading.Event,
        Lock=threading.Lock))
    msgs = [greeting(), _frame(1, 100)]
    with FakeXelaServer(msgs, interval_s=0.01, repeat_last=True) as server:
        sensor = XelaWebsocketSensor(server.url, timeout_s=1.0, max_age_s=10.0)
        try:
            go = threading.Barrier(2)

            def connect() -> None:
                go.wait()
                sensor.connect()

            threads = [threading.Thread(target=connect) for _ in range(2)]
            for th in threads:
                th.start()
            for th in threads:
                th.join(timeout=3)
            sensor.read()
            time.sleep(0.2)
            assert server.connections == 1
            assert sensor.frames_dropped_ == 0  # no second copy of each sweep
        finally:
            sensor.close()


def test_wait_for_stream_waits_longer_than_a_read_and_takes_no_frame() -> None:
    msgs = [greeting(), _frame(1, 100)]
    with FakeXelaServer(msgs, interval_s=0.01, hold_at=1) as server, \
            XelaWebsocketSensor(server.url, timeout_s=0.1, max_age_s=10.0) as sensor:
        resume = threading.Timer(0.3, server.release)  # the first frame comes after 0.3 s
        resume.start()
        try:
            assert sensor.wait_for_stream(2.0).seq == 1  # a read alone would time out
        finally:
            resume.cancel()
        assert sensor.read()[0, 0, 0] == 100  # the frame it saw is still the first read's
    with FakeXelaServer([]) as server:
        url = server.url
    down = XelaWebsocketSensor(url, connect_timeout_s=0.1)
    try:
        with pytest.raises(SensorTimeout, match=r"not connected to ws://"):
            down.wait_for_stream(0.3)
        with pytest.raises(ValueError, match="finite number > 0"):
            down.wait_for_stream(0.0)
    finally:
        down.close()
