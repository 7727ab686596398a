"""ROS bag import: where ramps and their last step end, off-ladder markers, header clocks.

Bags are written here with rosbags' ROS 1 writer, the way a recorder would store them.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from graspstate.data.camera import read_frame_times
from graspstate.data.rosbag import (
    FINAL_STEP_MAX_DURATION,
    TopicMap,
    read_rosbag,
    xela_message_definitions,
)
from graspstate.errors import InputError
from graspstate.features import raw_step_features

T0 = 1_700_000_000_000_000_000
DT = 25_000_000  # 40 Hz tactile
PER_STEP = 10
PKG = "xela_server_ros"
CAM = "/hand_camera"


class BagWriter:
    """A ROS 1 bag with XELA tactile, a force topic, step markers and optionally a camera."""

    def __init__(self, path: Path, *, marker: str = "std_msgs/msg/Int32",
                 force: str = "std_msgs/msg/Float64", camera: bool = False) -> None:
        ts = get_typestore(Stores.ROS1_NOETIC)
        types: dict[str, Any] = {}
        for name, text in xela_message_definitions().items():
            types.update(get_types_from_msg(text, name))
        ts.register(types)
        self.ts, self.T = ts, ts.types
        self.marker_type, self.force_type = marker, force
        self.w = Writer(path)
        self.w.open()
        self.c_tac = self.w.add_connection("/xServTopic", f"{PKG}/msg/SensStream", typestore=ts)
        self.c_force = self.w.add_connection("/grip_force", force, typestore=ts)
        self.c_step = self.w.add_connection("/force_step", marker, typestore=ts)
        self.c_cam = self.w.add_connection(CAM, "sensor_msgs/msg/Image", typestore=ts) \
            if camera else None

    def _header(self, t_ns: int) -> Any:
        stamp = self.T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        return self.T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="")

    def _put(self, conn: Any, t_ns: int, msg: Any, msgtype: str) -> None:
        self.w.write(conn, t_ns, self.ts.serialize_ros1(msg, msgtype))

    def marker(self, t_ns: int, value: float) -> None:
        self._put(self.c_step, t_ns, self.T[self.marker_type](data=value), self.marker_type)

    def force(self, t_ns: int, value: float, stamp_offset_ns: int = 0) -> None:
        if self.force_type == "std_msgs/msg/Float64":
            msg = self.T[self.force_type](data=float(value))
        else:
            vec = self.T["geometry_msgs/msg/Vector3"]
            msg = self.T[self.force_type](
                header=self._header(t_ns + stamp_offset_ns),
                wrench=self.T["geometry_msgs/msg/Wrench"](
                    force=vec(x=0.0, y=0.0, z=float(value)), torque=vec(x=0.0, y=0.0, z=0.0)))
        self._put(self.c_force, t_ns, msg, self.force_type)

    def tactile(self, t_ns: int, z: int) -> None:
        sensors = [self.T[f"{PKG}/msg/SensorFull"](
            message=0, time=0.0, model="uSCHa16", sensor_pos=pos,
            taxels=[self.T[f"{PKG}/msg/Taxel"](x=100, y=200, z=z) for _ in range(16)],
            forces=[]) for pos in (1, 2)]
        self._put(self.c_tac, t_ns, self.T[f"{PKG}/msg/SensStream"](sensors=sensors),
                  f"{PKG}/msg/SensStream")

    def image(self, t_ns: int, stamp_offset_ns: int = 0) -> None:
        assert self.c_cam is not None
        msg = self.T["sensor_msgs/msg/Image"](
            header=self._header(t_ns + stamp_offset_ns), height=8, width=8, encoding="rgb8",
            is_bigendian=0, step=24, data=np.full(192, 120, np.uint8))
        self._put(self.c_cam, t_ns, msg, "sensor_msgs/msg/Image")

    def ramp(self, t: int, n_steps: int = 4, *, float_markers: bool = False,
             camera_offset_ns: int | None = None, force_offset_ns: int = 0) -> int:
        """A ramp of n_steps x PER_STEP samples from t; returns the time after it."""
        for i in range(n_steps * PER_STEP):
            k = i // PER_STEP
            if i % PER_STEP == 0:
                self.marker(t - 5_000_000, 0.1 * (k + 1) if float_markers else k)
            self.force(t - 1_000_000, 0.1 * (k + 1), force_offset_ns)
            self.tactile(t, 37000 + 300 * (k + 1))
            if camera_offset_ns is not None:
                self.image(t + 2_000_000, camera_offset_ns)
            t += DT
        return t

    def idle(self, t: int, n: int, force: float = 0.0) -> int:
        """n tactile samples (XELA keeps publishing) with the given measured force."""
        for _ in range(n):
            self.force(t - 1_000_000, force)
            self.tactile(t, 37000)
            t += DT
        return t

    def close(self) -> None:
        self.w.close()


def _topics(**over: Any) -> TopicMap:
    doc: dict[str, Any] = {"object": "cup", "tactile": "/xServTopic", "force": "/grip_force",
                           "steps": "/force_step"}
    doc.update(over)
    return TopicMap.from_json(doc)


def _last_step_samples(trial: Any) -> int:
    return int((trial.step == trial.step[-1]).sum())


# ------------------------------------------------------- the last step's end
def test_last_step_ends_when_the_measured_force_drops(tmp_path: Path) -> None:
    bag = tmp_path / "tail.bag"
    w = BagWriter(bag)
    t = w.ramp(T0)
    w.idle(t, 80)  # released: 2 s of 0 N while XELA keeps publishing
    w.close()
    (trial,) = read_rosbag(bag, _topics())
    assert trial.n_steps == 4
    assert _last_step_samples(trial) == PER_STEP
    assert trial.duration_s == pytest.approx((4 * PER_STEP - 1) * DT / 1e9)
    feats = raw_step_features(trial)  # the last step keeps its gripping values
    np.testing.assert_allclose(feats[:, 2], [0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(feats[:, 0], [0, 300, 600, 900])


def test_last_step_ends_after_its_maximum_duration(tmp_path: Path) -> None:
    # the force reading stays up (no release seen): the step is cut at 1.5 x the median
    bag = tmp_path / "held.bag"
    w = BagWriter(bag)
    t = w.ramp(T0)
    w.idle(t, 80, force=0.4)
    w.close()
    (trial,) = read_rosbag(bag, _topics())
    assert trial.n_steps == 4
    kept = int(FINAL_STEP_MAX_DURATION * PER_STEP) + 1  # samples within the limit
    assert _last_step_samples(trial) == kept
    # the option, and switching both rules off (the old behaviour)
    (trial,) = read_rosbag(bag, _topics(final_step_max_duration=2.0))
    assert _last_step_samples(trial) == 2 * PER_STEP + 1
    (trial,) = read_rosbag(bag, _topics(final_step_max_duration=None,
                                        release_force_fraction=None))
    assert _last_step_samples(trial) == PER_STEP + 80


def test_last_step_of_every_ramp_is_ended(tmp_path: Path) -> None:
    bag = tmp_path / "two.bag"
    w = BagWriter(bag)
    t = w.idle(w.ramp(T0), 40)
    w.idle(w.ramp(t + 5_000_000), 40)
    w.close()
    trials = read_rosbag(bag, _topics())
    assert [tr.trial_id for tr in trials] == ["two_01", "two_02"]
    assert [_last_step_samples(tr) for tr in trials] == [PER_STEP, PER_STEP]


def test_the_cut_is_recorded_with_the_trial(tmp_path: Path) -> None:
    bag = tmp_path / "held.bag"
    w = BagWriter(bag)
    w.idle(w.ramp(T0), 80, force=0.4)
    w.close()
    (trial,) = read_rosbag(bag, _topics())
    cut = trial.extra["source"]["final_step_cut"]
    assert cut["rule"] == "final_step_max_duration"
    assert cut["samples_dropped"] == PER_STEP + 80 - (int(FINAL_STEP_MAX_DURATION * PER_STEP)
                                                      + 1)
    assert cut["kept_until_s"] == pytest.approx(trial.duration_s)
    assert cut["recorded_until_s"] == pytest.approx((4 * PER_STEP + 80 - 1) * DT / 1e9)
    (whole,) = read_rosbag(bag, _topics(final_step_max_duration=None,
                                        release_force_fraction=None))
    assert whole.extra["source"]["final_step_cut"] is None


def test_a_second_grip_under_the_same_marker_is_refused_not_dropped(tmp_path: Path) -> None:
    # single-step ramps all marked 0: a repeated marker is not lower, so the ramps share one
    # segment; cutting at the first release would silently drop the others
    bag = tmp_path / "single.bag"
    w = BagWriter(bag)
    t = T0
    for _ in range(3):
        t = w.idle(w.ramp(t, n_steps=1), 20)
    w.close()
    with pytest.raises(InputError, match="rises again") as exc:
        read_rosbag(bag, _topics(force_steps_N=[0.1]))
    assert exc.value.file == str(bag) and exc.value.field == "steps.topic"


def test_a_release_fluttering_around_the_threshold_is_one_release(tmp_path: Path) -> None:
    bag = tmp_path / "flutter.bag"
    w = BagWriter(bag)
    t = w.ramp(T0)
    for f in (0.06, 0.04, 0.055, 0.045, 0.06, 0.03, 0.0, 0.0):  # around 0.5 x 0.1 N
        t = w.idle(t, 1, force=f)
    w.close()
    (trial,) = read_rosbag(bag, _topics())
    assert trial.n_steps == 4 and _last_step_samples(trial) <= PER_STEP + 1


def test_final_step_options_are_checked() -> None:
    with pytest.raises(InputError, match="final_step_max_duration"):
        _topics(final_step_max_duration=0.5)
    with pytest.raises(InputError, match="release_force_fraction"):
        _topics(release_force_fraction=-1)
    with pytest.raises(InputError, match="header_offset_tolerance_s"):
        _topics(header_offset_tolerance_s=None)


# ------------------------------------------------------- off-ladder markers
def test_release_command_after_the_ramp_ends_it(tmp_path: Path) -> None:
    bag = tmp_path / "release.bag"
    w = BagWriter(bag, marker="std_msgs/msg/Float64")
    t = w.ramp(T0, float_markers=True)
    w.marker(t, 0.0)  # the controller opens the gripper: 0 N is off the ladder
    t = w.idle(t + DT, 20, force=0.4)  # dropped even though the force reading stays up
    w.marker(t, 5.0)  # "close fully", above the ladder: also no step
    t = w.idle(t + DT, 20, force=0.4)
    t = w.ramp(t + DT, n_steps=3, float_markers=True)
    w.marker(t, -1.0)
    w.idle(t + DT, 10)
    w.close()
    trials = read_rosbag(bag, _topics(final_step_max_duration=None,
                                      release_force_fraction=None))
    assert [tr.n_steps for tr in trials] == [4, 3]
    assert [tr.n_samples for tr in trials] == [4 * PER_STEP, 3 * PER_STEP]
    np.testing.assert_allclose(raw_step_features(trials[0])[:, 2], [0.1, 0.2, 0.3, 0.4])


def test_release_marker_between_samples_still_ends_the_ramp(tmp_path: Path) -> None:
    # 0 N release and the next ramp's 0.3 N start with no tactile sample in between:
    # the second ramp (logged from its third step) is still a trial of its own
    bag = tmp_path / "quick.bag"
    w = BagWriter(bag, marker="std_msgs/msg/Float64")
    t = w.ramp(T0, n_steps=2, float_markers=True)
    w.marker(t - 3_000_000, 0.0)
    for i in range(2 * PER_STEP):
        k = 2 + i // PER_STEP
        if i % PER_STEP == 0:
            w.marker(t - 2_000_000, 0.1 * (k + 1))
        w.force(t - 1_000_000, 0.1 * (k + 1))
        w.tactile(t, 37000)
        t += DT
    w.close()
    trials = read_rosbag(bag, _topics())
    assert [tr.n_steps for tr in trials] == [2, 2]
    assert trials[1].extra["source"]["first_step"] == 2
    assert trials[1].force_steps_N[0] == pytest.approx(0.3)


def test_negative_integer_marker_is_no_step(tmp_path: Path) -> None:
    bag = tmp_path / "int.bag"
    w = BagWriter(bag)
    t = w.ramp(T0)
    w.marker(t, -1)
    w.idle(t + DT, 30, force=0.4)
    w.close()
    (trial,) = read_rosbag(bag, _topics(final_step_max_duration=None))
    assert trial.n_samples == 4 * PER_STEP


def test_commanded_force_between_rungs_is_an_error(tmp_path: Path) -> None:
    bag = tmp_path / "gap.bag"
    w = BagWriter(bag, marker="std_msgs/msg/Float64")
    t = w.ramp(T0, n_steps=2, float_markers=True)
    w.marker(t, 0.35)  # between 0.2 and 0.5, near neither
    w.idle(t + DT, 5)
    w.close()
    with pytest.raises(InputError, match=r"gap\.bag: steps\.data=0\.35: .*/force_step.*"
                                         r"between force steps"):
        read_rosbag(bag, _topics(force_steps_N=[0.1, 0.2, 0.5]))


def test_a_commanded_force_halfway_between_rungs_is_an_error(tmp_path: Path) -> None:
    # 0.1 N markers read against a 0.2 N ladder: 0.3, 0.5, ... lie exactly halfway and
    # float rounding chose the rung, merging two commanded levels into one step
    bag = tmp_path / "half.bag"
    w = BagWriter(bag, marker="std_msgs/msg/Float64")
    t = w.ramp(T0, n_steps=3, float_markers=True)  # 0.1, 0.2, 0.3 N
    w.idle(t, 5)
    w.close()
    # (0.1, half a step below the ladder, is off it: "no step", its samples dropped)
    with pytest.raises(InputError, match=r"half\.bag: steps\.data=0\.30*4?: .*not within a "
                                         r"quarter step of any.*another ladder"):
        read_rosbag(bag, _topics(force_steps_N=[0.2, 0.4, 0.6]))


# ------------------------------------------------------------ header clocks
def _camera_bag(path: Path, camera_offset_ns: int, *, force_offset_ns: int = 0) -> Path:
    w = BagWriter(path, force="geometry_msgs/msg/WrenchStamped", camera=True)
    w.ramp(T0, camera_offset_ns=camera_offset_ns, force_offset_ns=force_offset_ns)
    w.close()
    return path


def test_header_clock_far_from_receive_time_is_refused(tmp_path: Path) -> None:
    bag = _camera_bag(tmp_path / "cam.bag", 30_000_000_000)  # camera PC 30 s ahead
    topics = _topics(time="header", camera=CAM)
    with pytest.raises(InputError, match=r"cam\.bag: camera\.topic='/hand_camera': .*"
                                         r"\+30\.000 s from the bag's receive time"):
        read_rosbag(bag, topics, camera_dir=tmp_path / "out")
    # the bag clock does not care
    (trial,) = read_rosbag(bag, _topics(camera=CAM), camera_dir=tmp_path / "out")
    # (the last frame is logged 2 ms after the ramp's last sample)
    assert read_frame_times(trial.camera_path).size == 4 * PER_STEP - 1
    # with the check loosened, the ramp has no frame on the camera's clock: also refused
    with pytest.raises(InputError, match="no camera frame inside trial cam"):
        read_rosbag(bag, _topics(time="header", camera=CAM, header_offset_tolerance_s=31),
                    camera_dir=tmp_path / "out2")


def test_stamped_force_far_from_receive_time_is_refused(tmp_path: Path) -> None:
    bag = _camera_bag(tmp_path / "f.bag", 0, force_offset_ns=-2_000_000_000)
    with pytest.raises(InputError, match=r"force\.topic='/grip_force': .*-2\.00\d s"):
        read_rosbag(bag, _topics(time="header", camera=CAM), camera_dir=tmp_path / "out")


def test_header_clock_within_tolerance_is_used(tmp_path: Path) -> None:
    # frames logged 2 ms after each sample, stamped 40 ms before that (camera latency)
    bag = _camera_bag(tmp_path / "ok.bag", -40_000_000)
    (trial,) = read_rosbag(bag, _topics(time="header", camera=CAM),
                           camera_dir=tmp_path / "out")
    times = read_frame_times(trial.camera_path)
    # on the stamps' clock the first two frames precede the ramp's first sample
    assert times.size == 4 * PER_STEP - 2
    assert times[0] == pytest.approx(2 * DT / 1e9 - 0.038, abs=1e-6)


def test_camera_without_frames_in_a_ramp_is_an_error(tmp_path: Path) -> None:
    bag = tmp_path / "gone.bag"
    w = BagWriter(bag, camera=True)
    t = w.idle(w.ramp(T0, camera_offset_ns=0), 20)
    w.ramp(t + DT)  # the camera driver died: no frames in the second ramp
    w.close()
    with pytest.raises(InputError, match=r"gone\.bag: camera\.topic='/hand_camera': no camera "
                                         r"frame inside trial gone_02 \(1700000001\.525\.\."
                                         r"1700000002\.500 s on the bag clock; its 40 frames "
                                         r"span 1700000000\.002\.\.1700000000\.977 s\)"):
        read_rosbag(bag, _topics(camera=CAM), camera_dir=tmp_path / "out")


# ------------------------------------------------- what a lab's own bags hold
def test_a_topic_with_two_publishers_is_read_whole(tmp_path: Path) -> None:
    # ROS 1 records one connection per publisher: here the ramp node publishes steps 0-1
    # and a second node (e.g. `rostopic pub`) steps 2-3 on the same /force_step
    bag = tmp_path / "two_pub.bag"
    w = BagWriter(bag)
    second = w.w.add_connection("/force_step", "std_msgs/msg/Int32", typestore=w.ts,
                                callerid="/teleop")
    t = T0
    for k in range(4):
        msg = w.ts.serialize_ros1(w.T["std_msgs/msg/Int32"](data=k), "std_msgs/msg/Int32")
        w.w.write(w.c_step if k < 2 else second, t - 5_000_000, msg)
        for _ in range(PER_STEP):
            w.force(t - 1_000_000, 0.1 * (k + 1))
            w.tactile(t, 37000 + 300 * k)
            t += DT
    w.close()
    (trial,) = read_rosbag(bag, _topics(final_step_max_duration=None,
                                        release_force_fraction=None))
    assert trial.n_steps == 4 and trial.n_samples == 4 * PER_STEP
    np.testing.assert_allclose(raw_step_features(trial)[:, 2], [0.1, 0.2, 0.3, 0.4])


def test_a_non_ascii_bag_name_gives_a_valid_trial_id(tmp_path: Path) -> None:
    bag = tmp_path / "essai_café.bag"
    w = BagWriter(bag)
    w.idle(w.ramp(T0), 5)
    w.close()
    (trial,) = read_rosbag(bag, _topics())
    assert trial.trial_id == "essai_caf_"


def _marked_steps(bag: Path, markers: Sequence[int], *, force: bool) -> Path:
    """A bag of one step per marker, PER_STEP tactile samples each (and force, if asked)."""
    w = BagWriter(bag)
    t = T0
    for k in markers:
        w.marker(t - 5_000_000, k)
        for _ in range(PER_STEP):
            if force:
                w.force(t - 1_000_000, 0.1 * k)
            w.tactile(t, 37000)
            t += DT
    w.close()
    return bag


def test_a_topic_without_messages_is_named(tmp_path: Path) -> None:
    # the force node was not running: its topic is there, empty
    bag = _marked_steps(tmp_path / "silent.bag", range(3), force=False)
    with pytest.raises(InputError, match=r"silent\.bag: force\.topic='/grip_force': no "
                                         r"messages"):
        read_rosbag(bag, _topics())


def test_the_camera_is_read_only_within_each_ramp(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    # a session of several ramps: each ramp's video must not re-read the whole camera topic
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "session.bag"
    w = BagWriter(bag, camera=True)
    t = T0
    for _ in range(4):
        t = w.idle(w.ramp(t, camera_offset_ns=0), 10) + DT
    w.close()
    images = []
    deserialize = AnyReader.deserialize

    def counting(self: Any, raw: bytes, typename: str) -> Any:
        if typename.endswith("Image"):
            images.append(typename)
        return deserialize(self, raw, typename)

    monkeypatch.setattr(AnyReader, "deserialize", counting)
    for clock in ("bag", "header"):
        images.clear()
        trials = read_rosbag(bag, _topics(camera=CAM, time=clock), camera_dir=tmp_path / clock)
        assert [read_frame_times(tr.camera_path).size for tr in trials] == [4 * PER_STEP - 1] * 4
        # 160 frames: read once per ramp window (+ once for the header clock check)
        assert len(images) <= 160 * (2 if clock == "header" else 1)


def test_a_typo_in_the_topics_file_is_refused() -> None:
    with pytest.raises(InputError, match=r"tactile\.left_sesnor: unknown field"):
        _topics(tactile={"topic": "/xServTopic", "left_sesnor": 3})
    with pytest.raises(InputError, match=r"final_step_max_duraton: unknown field"):
        _topics(final_step_max_duraton=None)
    with pytest.raises(InputError, match=r"force\.abs='false': must be true or false"):
        _topics(force={"topic": "/grip_force", "abs": "false"})


def test_an_integer_marker_beyond_the_ladder_is_named(tmp_path: Path) -> None:
    # a controller counting steps from 1 reaches 14 on a 14-rung ladder
    bag = _marked_steps(tmp_path / "one_based.bag", (12, 13, 14), force=True)
    with pytest.raises(InputError, match=r"one_based\.bag: steps\.data=14: .*/force_step.*"
                                         r"0\.\.13"):
        read_rosbag(bag, _topics())


def test_a_step_without_samples_is_named(tmp_path: Path) -> None:
    # the marker for step 2 is followed by step 3's before XELA published a sample
    bag = tmp_path / "short.bag"
    w = BagWriter(bag)
    t = T0
    for k in range(4):
        w.marker(t - 5_000_000, k)
        for _ in range(0 if k == 2 else PER_STEP):
            w.force(t - 1_000_000, 0.1 * (k + 1))
            w.tactile(t, 37000)
            t += DT
    w.close()
    with pytest.raises(InputError, match=r"short\.bag: steps\.topic='/force_step': no tactile "
                                         r"sample under step 2 .*1700000000\.500 s"):
        read_rosbag(bag, _topics())


# ------------------------------------------------------------------ memory
def _traced_peak(fn: Any) -> int:
    """Peak traced memory (bytes) while ``fn()`` runs."""
    import tracemalloc

    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def _read_only(bag: Path) -> None:
    """What rosbags itself needs to go through the bag (its index, a chunk at a time)."""
    from rosbags.highlevel import AnyReader

    from graspstate.data.rosbag import make_typestore

    with AnyReader([bag], default_typestore=make_typestore()) as reader:
        for _ in reader.messages(connections=reader.connections):
            pass


def test_memory_is_bounded_by_the_ramps_not_by_the_bag(tmp_path: Path) -> None:
    # XELA publishes all the time: 2000 samples before the first marker and 2000 after the
    # release marker, around one ramp of 40. Holding every sample's (2, 16, 3) float64
    # counts would need at least 768 bytes a sample beyond what rosbags needs to read the
    # bag; the importer keeps the ramp's counts and a few int64 per message.
    idle = 2000

    def bag_with(before: int, after: int, name: str) -> Path:
        bag = tmp_path / name
        w = BagWriter(bag)
        w.idle(T0 - before * DT, before)
        t = w.ramp(T0)
        w.marker(t, -1)  # off the ladder: the samples after it are dropped
        w.idle(t + DT, after, force=0.4)
        w.close()
        return bag

    short, long = bag_with(0, 5, "short.bag"), bag_with(idle, idle, "long.bag")
    topics = _topics()
    (expected,) = read_rosbag(short, topics)  # also warms up imports and caches
    _read_only(short)
    got: list[Any] = []
    peaks = {bag: (_traced_peak(lambda b=bag: got.append(read_rosbag(b, topics))),
                   _traced_peak(lambda b=bag: _read_only(b)))
             for bag in (short, long)}
    ((short_peak, short_floor), (long_peak, long_floor)) = peaks.values()
    extra_samples = 2 * idle - 5
    held_per_extra_sample = ((long_peak - long_floor) - (short_peak - short_floor)) \
        / extra_samples
    assert held_per_extra_sample < 768 / 4, held_per_extra_sample
    (trial,) = got[-1]
    assert trial.n_samples == 4 * PER_STEP and trial.extra["source"]["start_ns"] == T0
    for field in ("time_s", "force_N", "step", "tactile"):
        np.testing.assert_array_equal(getattr(trial, field), getattr(expected, field))
    np.testing.assert_allclose(raw_step_features(trial)[:, 0], [0, 300, 600, 900])


# ------------------------------------------------------------------ shared topics
def test_a_commanded_force_topic_can_be_both_force_and_steps(tmp_path: Path) -> None:
    """A gripper without a force sensor logs its Float64 command once: each message is the
    force and the step marker (a message used to go to the force only, and the bag was
    refused as having no step markers)."""
    bag = tmp_path / "cmd.bag"
    w = BagWriter(bag)
    t = T0
    for i in range(4 * PER_STEP):
        k = i // PER_STEP
        if i % PER_STEP == 0:
            w.force(t - 5_000_000, 0.1 * (k + 1))  # on /grip_force
        w.tactile(t, 37000 + 300 * (k + 1))
        t += DT
    w.force(t, 0.0)            # the release command: off the ladder, ends the ramp
    t = w.idle(t + DT, 5)
    w.close()
    (trial,) = read_rosbag(bag, _topics(steps="/grip_force"))
    np.testing.assert_array_equal(trial.step, np.repeat(np.arange(4), PER_STEP))
    np.testing.assert_allclose(trial.force_N, 0.1 * (trial.step + 1))
    np.testing.assert_allclose(raw_step_features(trial)[:, 0], 300.0 * np.arange(4))  # - step 0


@pytest.mark.parametrize("over, field", [
    ({"force": "/xServTopic"}, "force.topic"),
    ({"steps": "/xServTopic"}, "steps.topic"),
    ({"camera": "/xServTopic"}, "camera.topic"),
    ({"camera": "/grip_force"}, "force.topic"),
])
def test_the_tactile_and_camera_topics_cannot_be_shared(over: dict[str, str],
                                                        field: str) -> None:
    with pytest.raises(InputError, match=rf"{field}='/[a-zA-Z_]+': is the (tactile|camera) "):
        _topics(**over)
