"""Memory and time of the ROS bag importer on a long bag that holds a few ramps.

    .venv/bin/python benchmarks/bench_rosbag.py [--minutes 8] [--ramps 4] [--rounds 1]

Writes, with rosbags' ROS 1 writer, a bag of ``--minutes`` of XELA ``SensStream`` messages
at 100 Hz (two uSkin 4x4 fingertips and a third sensor on the bus), a grip force at 100 Hz
(``std_msgs/Float64``) and ``--ramps`` ramps of 14 one-second force steps (``std_msgs/Int32``
markers), each followed by an off-ladder release marker (-1) while XELA keeps publishing.
Then, in the same run, imports it with :func:`graspstate.data.rosbag.read_rosbag` and with
the peer, a faithful copy of the importer's previous whole-bag collection (every tactile
message deserialised into a (2, 16, 3) float64 array kept in a list before the ramps are
found; labelled ``PEER`` below), and prints for each the import time (best of
``--rounds``, untraced) and the peak traced memory (``tracemalloc``, one traced run), with
the ratios, and the peak of rosbags alone going through the bag (its index and a chunk at
a time: a floor neither importer can go below). Checks that both give the same trials.
"""

from __future__ import annotations

import argparse
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from graspstate.data import rosbag as rb
from graspstate.data.trial import Trial
from graspstate.errors import InputError

HZ = 100
DT_NS = 1_000_000_000 // HZ
T0_NS = 1_700_000_000_000_000_000
STEP_S = 1.0
N_STEPS = 14
PKG = "xela_server_ros"


def write_bag(path: Path, minutes: float, ramps: int, seed: int = 0) -> dict[str, int]:
    """A ROS 1 bag as described in the module docstring; returns its message counts."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    types: dict[str, Any] = {}
    for name, text in rb.xela_message_definitions().items():
        types.update(get_types_from_msg(text, name))
    ts.register(types)
    T = ts.types
    taxel, sensor_full = T[f"{PKG}/msg/Taxel"], T[f"{PKG}/msg/SensorFull"]
    stream_type = f"{PKG}/msg/SensStream"
    rng = np.random.default_rng(seed)
    n = int(minutes * 60 * HZ)
    per_step = int(STEP_S * HZ)
    ramp_len = N_STEPS * per_step
    # ramps spread over the bag, with idle time (gripper open, XELA publishing) between
    gap = (n - ramps * ramp_len) // (ramps + 1)
    if gap < per_step:
        raise SystemExit("the bag is too short for that many ramps")
    starts = [gap + r * (ramp_len + gap) for r in range(ramps)]
    counts = {"tactile": 0, "force": 0, "markers": 0, "kept": ramps * ramp_len}
    with Writer(path) as w:
        c_tac = w.add_connection("/xServTopic", stream_type, typestore=ts)
        c_force = w.add_connection("/grip_force", "std_msgs/msg/Float64", typestore=ts)
        c_step = w.add_connection("/force_step", "std_msgs/msg/Int32", typestore=ts)
        ramp_at = 0
        for i in range(n):
            t = T0_NS + i * DT_NS
            if ramp_at < ramps and i >= starts[ramp_at] + ramp_len:
                w.write(c_step, t - 5_000_000,
                        ts.serialize_ros1(T["std_msgs/msg/Int32"](data=-1),
                                          "std_msgs/msg/Int32"))
                counts["markers"] += 1
                ramp_at += 1
            in_ramp = ramp_at < ramps and i >= starts[ramp_at]
            k = (i - starts[ramp_at]) // per_step if in_ramp else -1
            if in_ramp and (i - starts[ramp_at]) % per_step == 0:
                w.write(c_step, t - 5_000_000,
                        ts.serialize_ros1(T["std_msgs/msg/Int32"](data=k),
                                          "std_msgs/msg/Int32"))
                counts["markers"] += 1
            force = 0.1 * (k + 1) + rng.normal(0, 0.002) if in_ramp else abs(rng.normal(0, 0.002))
            w.write(c_force, t - 1_000_000,
                    ts.serialize_ros1(T["std_msgs/msg/Float64"](data=float(force)),
                                      "std_msgs/msg/Float64"))
            counts["force"] += 1
            z = rng.integers(30000, 40000, size=(2, 16)) + (300 * (k + 1) if in_ramp else 0)
            sensors = [sensor_full(message=i, time=t / 1e9, model="uSCHa16", sensor_pos=pos,
                                   taxels=[taxel(x=100, y=200, z=int(v)) for v in z[f]],
                                   forces=[]) for f, pos in enumerate((1, 2))]
            sensors.append(sensor_full(message=i, time=t / 1e9, model="x", sensor_pos=7,
                                       taxels=[], forces=[]))
            w.write(c_tac, t, ts.serialize_ros1(T[stream_type](sensors=sensors), stream_type))
            counts["tactile"] += 1
    return counts


# ------------------------------------------------------------------------------------------
# PEER: a faithful copy of the importer's previous whole-bag collection (graspstate before
# the two-pass reader): every tactile message is deserialised and its (2, 16, 3) float64
# counts are kept in a list, with the forces and markers as lists of tuples, before the
# ramps are found. Only the collection is copied; the trials are built by the importer's
# own _segment_trial. Not used by graspstate itself.
# ------------------------------------------------------------------------------------------
class PeerSegment:
    """PEER: one ramp as lists, as the previous importer held it."""

    def __init__(self, start_ns: int) -> None:
        self.start_ns = self.end_ns = start_ns
        self.times_ns: list[int] = []
        self.forces: list[float] = []
        self.steps: list[int] = []
        self.tactile: list[np.ndarray] = []
        self.final_cut: dict[str, Any] | None = None


def peer_scan(reader: Any, conns: dict[str, list[Any]], topics: rb.TopicMap, where: str
              ) -> list[PeerSegment]:
    """PEER: the previous ``_scan``, word for word but for the segment class and the
    helpers' module prefix."""
    wanted = [c for topic in (topics.tactile_topic, topics.force_topic, topics.steps_topic)
              for c in conns[topic]]
    forces: list[tuple[int, float]] = []
    markers: list[tuple[int, int | None]] = []
    samples: list[tuple[int, np.ndarray]] = []
    offsets: dict[str, list[int]] = {}
    kinds = {c.msgtype: rb._norm_type(c.msgtype) for c in wanted}
    for conn, bag_ns, raw in reader.messages(connections=wanted):
        msg = reader.deserialize(raw, conn.msgtype)
        t_ns, offset = rb._stamp_ns(msg, bag_ns, topics.time_source)
        if offset is not None:
            offsets.setdefault(conn.topic, []).append(offset)
        if conn.topic == topics.force_topic:
            value = rb.force_value(msg, kinds[conn.msgtype], topics.force_field, where=where)
            value *= topics.force_scale
            forces.append((t_ns, abs(value) if topics.force_abs else value))
        elif conn.topic == topics.steps_topic:
            markers.append((t_ns, rb.step_index(msg, kinds[conn.msgtype],
                                                topics.force_steps_N, where=where,
                                                topic=conn.topic)))
        else:
            samples.append((t_ns, rb.xela_fingertips(msg, topics.left_sensor,
                                                     topics.right_sensor, where=where)))
    for role, topic in (("tactile", topics.tactile_topic), ("force", topics.force_topic),
                        ("steps", topics.steps_topic)):
        rb._check_header_offset(offsets.get(topic, []), topic, role, topics, where)
    for role, topic, got in (("tactile", topics.tactile_topic, samples),
                             ("force", topics.force_topic, forces),
                             ("steps", topics.steps_topic, markers)):
        if not got:
            raise InputError("no messages on this topic in the bag", file=where,
                             field=f"{role}.topic", value=topic)
    forces.sort(key=lambda e: e[0])
    markers.sort(key=lambda e: e[0])
    samples.sort(key=lambda e: e[0])
    f_t = np.asarray([t for t, _ in forces], dtype=np.int64)
    m_t = np.asarray([t for t, _ in markers], dtype=np.int64)
    s_t = np.asarray([t for t, _ in samples], dtype=np.int64)
    fi = np.searchsorted(f_t, s_t, side="right") - 1
    mi = np.searchsorted(m_t, s_t, side="right") - 1
    off_before = np.cumsum([k is None for _, k in markers])
    segments: list[PeerSegment] = []
    current: PeerSegment | None = None
    prev_step: int | None = None
    prev_m = -1
    for j, (t_ns, tac) in enumerate(samples):
        if fi[j] < 0 or mi[j] < 0:
            continue
        m = int(mi[j])
        step = markers[m][1]
        released = prev_m >= 0 and off_before[m] != off_before[prev_m]
        prev_m = m
        if step is None or released or (prev_step is not None and step < prev_step):
            if current is not None:
                segments.append(current)
            current = None
            prev_step = None
        if step is None:
            continue
        prev_step = step
        if current is None:
            current = PeerSegment(t_ns)
        if current.times_ns and t_ns <= current.times_ns[-1]:
            continue
        if current.steps and step > current.steps[-1] + 1:
            missing = current.steps[-1] + 1
            raise InputError(
                f"no tactile sample under step {missing} "
                f"({topics.force_steps_N[missing]:g} N): the ramp goes from step "
                f"{current.steps[-1]} to step {step} at {t_ns / 1e9:.3f} s on the "
                f"{topics.time_source} clock (a marker lost, or a step shorter than the "
                "tactile period); a trial's steps follow one another",
                file=where, field="steps.topic", value=topics.steps_topic)
        current.times_ns.append(t_ns)
        current.forces.append(forces[int(fi[j])][1])
        current.steps.append(step)
        current.tactile.append(tac)
        current.end_ns = t_ns
    if current is not None:
        segments.append(current)
    segments = [s for s in segments if s.times_ns]
    for seg in segments:
        peer_end_final_step(seg, topics, where)
    return segments


def peer_end_final_step(seg: PeerSegment, topics: rb.TopicMap, where: str) -> None:
    """PEER: the last step ended by the importer's own rule, applied to the lists."""
    n = len(seg.times_ns)
    arrays = rb._Segment(seg.start_ns, seg.end_ns, np.asarray(seg.times_ns, dtype=np.int64),
                         np.asarray(seg.forces, dtype=np.float64),
                         np.asarray(seg.steps, dtype=np.int64), np.arange(n),
                         np.zeros(n, np.int64))
    rb._end_final_step(arrays, topics, where)
    end = arrays.times_ns.size
    seg.final_cut = arrays.final_cut
    del seg.times_ns[end:], seg.forces[end:], seg.steps[end:], seg.tactile[end:]
    seg.end_ns = seg.times_ns[-1]


def peer_read(bag: Path, topics: rb.TopicMap) -> list[Trial]:
    """PEER: the previous import of a bag without camera, built on :func:`peer_scan`."""
    from rosbags.highlevel import AnyReader

    with AnyReader([bag], default_typestore=rb.make_typestore()) as reader:
        rb._register_bag_types(reader)
        conns: dict[str, list[Any]] = {}
        for c in reader.connections:
            conns.setdefault(c.topic, []).append(c)
        segments = peer_scan(reader, conns, topics, str(bag))
    trials = []
    for i, seg in enumerate(segments):
        as_new = rb._Segment(seg.start_ns, seg.end_ns,
                             np.asarray(seg.times_ns, dtype=np.int64),
                             np.asarray(seg.forces, dtype=np.float64),
                             np.asarray(seg.steps, dtype=np.int64),
                             np.empty(0, np.int64), np.empty(0, np.int64),
                             tactile=np.stack(seg.tactile), final_cut=seg.final_cut)
        trials.append(rb._segment_trial(as_new, "cup", f"bench_{i + 1:02d}", topics, None, bag))
    return trials
# ----------------------------------------------------------------------------- end of PEER


def rosbags_only(bag: Path) -> None:
    """rosbags going through every message of the bag, nothing deserialised or kept."""
    from rosbags.highlevel import AnyReader

    with AnyReader([bag], default_typestore=rb.make_typestore()) as reader:
        for _ in reader.messages(connections=reader.connections):
            pass


def best_time(fn: Callable[[], object], rounds: int, results: dict[str, Any],
              name: str) -> float:
    """Best wall time (s) of ``rounds`` untraced calls; the last result goes in
    ``results[name]``."""
    best = float("inf")
    for _ in range(rounds):
        t = time.perf_counter()
        results[name] = fn()
        best = min(best, time.perf_counter() - t)
    return best


def traced_peak(fn: Callable[[], object]) -> int:
    """Peak traced memory (bytes) of one call."""
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def main() -> None:
    """Write the bag, run both importers and rosbags alone, print the figures."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=8.0)
    ap.add_argument("--ramps", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=1)
    args = ap.parse_args()
    topics = rb.TopicMap.from_json({"object": "cup", "trial_id": "bench",
                                    "tactile": "/xServTopic", "force": "/grip_force",
                                    "steps": "/force_step"})
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "long.bag"
        t = time.perf_counter()
        counts = write_bag(bag, args.minutes, args.ramps)
        print(f"bag: {args.minutes:g} min, {counts['tactile']} tactile + {counts['force']} "
              f"force + {counts['markers']} marker messages, {args.ramps} ramps of "
              f"{N_STEPS} x {STEP_S:g} s ({counts['kept']} samples in ramps, "
              f"{bag.stat().st_size / 1e6:.1f} MB; written in {time.perf_counter() - t:.1f} s)")
        runs = {"new (read_rosbag, two passes)": lambda: rb.read_rosbag(bag, topics),
                "PEER (previous whole-bag collection)": lambda: peer_read(bag, topics),
                "rosbags alone (read every message)": lambda: rosbags_only(bag)}
        rosbags_only(bag)  # imports and caches, not timed
        results: dict[str, Any] = {}
        figures = {name: (best_time(fn, args.rounds, results, name), traced_peak(fn))
                   for name, fn in runs.items()}
        new, old = results["new (read_rosbag, two passes)"], \
            results["PEER (previous whole-bag collection)"]
        same = len(new) == len(old) and all(
            np.array_equal(getattr(a, f), getattr(b, f))
            for a, b in zip(new, old, strict=True)
            for f in ("time_s", "force_N", "step", "tactile"))
        kept = sum(tr.n_samples for tr in new)
        print(f"trials: {len(new)}, {kept} samples kept after the last-step cuts; "
              f"identical to the peer's: {same}")
        out_mb = sum(tr.tactile.nbytes + tr.time_s.nbytes + tr.force_N.nbytes
                     + tr.step.nbytes for tr in new) / 1e6
        print(f"{'':38s} {'time s':>8s} {'peak MB':>9s}")
        for name, (secs, peak) in figures.items():
            print(f"{name:38s} {secs:8.2f} {peak / 1e6:9.1f}")
        (t_new, p_new), (t_old, p_old), (_, p_floor) = figures.values()
        print(f"the trials' own arrays: {out_mb:.1f} MB")
        print(f"ratios PEER / new: time {t_old / t_new:.2f}x, peak memory "
              f"{p_old / p_new:.1f}x; above rosbags alone: PEER "
              f"{(p_old - p_floor) / 1e6:.1f} MB, new {(p_new - p_floor) / 1e6:.1f} MB "
              f"({(p_old - p_floor) / max(p_new - p_floor, 1):.1f}x)")


if __name__ == "__main__":
    main()
