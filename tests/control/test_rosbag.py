"""ROS bag import on bags written here with rosbags' own writers (ROS 1, ROS 2 db3 and mcap)."""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from graspstate.cli import main
from graspstate.data.camera import read_mp4
from graspstate.data.rosbag import TopicMap, read_rosbag, xela_message_definitions
from graspstate.data.store import Dataset
from graspstate.errors import InputError
from graspstate.features import raw_step_features

N_STEPS = 4
PER_STEP = 5
DT_NS = 20_000_000  # 50 Hz tactile
T0_NS = 1_700_000_000_000_000_000


def _typestore(ros1: bool, int16_taxels: bool = False):
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    types = {}
    for name, text in xela_message_definitions().items():
        if int16_taxels and name.endswith("/Taxel"):
            text = text.replace("uint16", "int16")
        types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts


def _jpeg(img: np.ndarray) -> bytes:
    codec = av.CodecContext.create("mjpeg", "w")
    codec.width, codec.height = img.shape[1], img.shape[0]
    codec.pix_fmt = "yuvj420p"
    codec.time_base = Fraction(1, 25)
    frame = av.VideoFrame.from_ndarray(img, format="rgb24").reformat(format="yuvj420p")
    return b"".join(bytes(p) for p in [*codec.encode(frame), *codec.encode(None)])


def _expected(rng: np.random.Generator):
    n = N_STEPS * PER_STEP
    tactile = rng.integers(30000, 40000, size=(n, 2, 16, 3)).astype(np.float64)
    step = np.repeat(np.arange(N_STEPS), PER_STEP)
    tactile[:, :, :, 2] += step[:, None, None] * 300
    force = 0.1 * (step + 1) + rng.normal(0, 0.002, n)
    return tactile, force, step


def write_bag(path: Path, *, kind: str, force_type: str = "float", marker: str = "int",
              camera: str | None = None, seed: int = 0, ramps: int = 1,
              int16_taxels: bool = False, wrench_stamp_offset_ns: int = -1_000_000):
    """Write a bag; returns the per-ramp expected (tactile, force, step)."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    ros1 = kind == "ros1"
    ts = _typestore(ros1, int16_taxels)
    T = ts.types
    pkg = "xela_server_ros" if ros1 else "xela_server_ros2"
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    if ros1:
        writer = Writer1(path)
    else:
        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
    rng = np.random.default_rng(seed)
    expected = []
    header_cls, time_cls = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]

    def header(t_ns: int):
        stamp = time_cls(sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        return header_cls(seq=0, stamp=stamp, frame_id="") if ros1 else \
            header_cls(stamp=stamp, frame_id="")

    with writer:
        c_tac = writer.add_connection("/xServTopic", f"{pkg}/msg/SensStream", typestore=ts)
        ftype = "std_msgs/msg/Float64" if force_type == "float" else \
            "geometry_msgs/msg/WrenchStamped"
        c_force = writer.add_connection("/grip_force", ftype, typestore=ts)
        mtype = "std_msgs/msg/Int32" if marker == "int" else "std_msgs/msg/Float64"
        c_step = writer.add_connection("/force_step", mtype, typestore=ts)
        ctype = {"raw": "sensor_msgs/msg/Image", "jpeg": "sensor_msgs/msg/CompressedImage"}
        c_cam = writer.add_connection("/hand_camera", ctype[camera], typestore=ts) \
            if camera else None
        t = T0_NS
        for _ in range(ramps):
            tactile, force, step = _expected(rng)
            expected.append((tactile, force, step))
            for i in range(len(step)):
                if i % PER_STEP == 0:
                    k = int(step[i])
                    m = T[mtype](data=k if marker == "int" else 0.1 * (k + 1))
                    writer.write(c_step, t - 5_000_000, ser(m, mtype))
                if force_type == "float":
                    fm = T[ftype](data=float(force[i]))
                else:
                    vec = T["geometry_msgs/msg/Vector3"]
                    fm = T[ftype](header=header(t + wrench_stamp_offset_ns), wrench=T[
                        "geometry_msgs/msg/Wrench"](force=vec(x=0.0, y=float(force[i]), z=0.0),
                                                    torque=vec(x=0.0, y=0.0, z=0.0)))
                writer.write(c_force, t - 1_000_000, ser(fm, ftype))
                sensors = []
                for pos, finger in ((1, 0), (2, 1)):
                    vals = tactile[i, finger].astype(np.int64)
                    if int16_taxels:  # what an int16 Taxel definition stores
                        vals = np.where(vals >= 32768, vals - 65536, vals)
                    taxels = [T[f"{pkg}/msg/Taxel"](x=int(v[0]), y=int(v[1]), z=int(v[2]))
                              for v in vals]
                    sensors.append(T[f"{pkg}/msg/SensorFull"](
                        message=i, time=t / 1e9, model="uSCHa16", sensor_pos=pos,
                        taxels=taxels, forces=[]))
                # a third sensor on the bus that is not a fingertip
                sensors.append(T[f"{pkg}/msg/SensorFull"](
                    message=i, time=t / 1e9, model="x", sensor_pos=7, taxels=[], forces=[]))
                writer.write(c_tac, t, ser(T[f"{pkg}/msg/SensStream"](sensors=sensors),
                                           f"{pkg}/msg/SensStream"))
                if c_cam is not None and i % 2 == 0:
                    img = np.zeros((32, 48, 3), np.uint8)
                    img[:, :, 0] = 40 + 8 * i
                    img[:, :, 1] = 200
                    if camera == "raw":
                        cm = T["sensor_msgs/msg/Image"](
                            header=header(t), height=32, width=48, encoding="bgr8",
                            is_bigendian=0, step=48 * 3,
                            data=np.ascontiguousarray(img[:, :, ::-1]).reshape(-1))
                    else:
                        cm = T["sensor_msgs/msg/CompressedImage"](
                            header=header(t), format="jpeg",
                            data=np.frombuffer(_jpeg(img), np.uint8))
                    writer.write(c_cam, t + 2_000_000, ser(cm, ctype[camera]))
                t += DT_NS
            t += 500_000_000
    return expected


def _topics(tmp_path: Path, **over) -> Path:
    doc = {"format_version": 1, "object": "rice_ball",
           "tactile": {"topic": "/xServTopic", "left_sensor": 1, "right_sensor": 2},
           "force": {"topic": "/grip_force"}, "steps": {"topic": "/force_step"}}
    doc.update(over)
    path = tmp_path / "topics.json"
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize("kind,force_type,marker,camera", [
    ("ros1", "float", "int", "raw"),
    ("db3", "wrench", "float", "jpeg"),
    ("mcap", "float", "int", None),
])
def test_bag_to_trials(tmp_path: Path, kind: str, force_type: str, marker: str,
                       camera: str | None) -> None:
    bag = tmp_path / ("ramp.bag" if kind == "ros1" else "ramp")
    (tactile, force, step), = write_bag(bag, kind=kind, force_type=force_type, marker=marker,
                                        camera=camera)
    extra = {"camera": {"topic": "/hand_camera"}} if camera else {}
    topics = TopicMap.load(_topics(tmp_path, **extra))
    trials = read_rosbag(bag, topics, camera_dir=tmp_path / "cam")
    assert len(trials) == 1
    trial = trials[0]
    trial.validate()
    np.testing.assert_array_equal(trial.tactile, tactile)
    np.testing.assert_allclose(trial.force_N, force, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(trial.step, step)
    np.testing.assert_allclose(np.diff(trial.time_s), DT_NS / 1e9, atol=1e-9)
    assert trial.time_s[0] == 0.0
    feats = raw_step_features(trial)
    assert feats.shape == (N_STEPS, 3)
    if camera:
        frames, times = read_mp4(trial.camera_path)
        assert frames.shape[1:] == (32, 48, 3)
        assert times[0] == pytest.approx(0.002, abs=1e-3)
        # bgr8 / JPEG decoded back to RGB: the red channel ramps, green stays high
        assert abs(int(frames[0, 10, 10, 1]) - 200) < 12
        assert frames[-1, 10, 10, 0] > frames[0, 10, 10, 0] + 40
    else:
        assert trial.camera_path is None


def test_header_time_uses_the_stamps(tmp_path: Path) -> None:
    # force messages are logged 1 ms before each tactile sample but stamped 1 ms after it
    bag = tmp_path / "stamped.bag"
    (_, force, _), = write_bag(bag, kind="ros1", force_type="wrench",
                               wrench_stamp_offset_ns=1_000_000)
    by_bag = read_rosbag(bag, TopicMap.load(_topics(tmp_path)))[0]
    np.testing.assert_allclose(by_bag.force_N, force, atol=1e-12)
    by_stamp = read_rosbag(bag, TopicMap.load(_topics(tmp_path, time="header")))[0]
    # on the stamps' clock each sample sees the previous force; the first sample has none
    # yet (dropped), and the tactile (no header) keeps its bag time
    np.testing.assert_allclose(by_stamp.force_N, force[:-1], atol=1e-12)
    assert by_stamp.n_samples == by_bag.n_samples - 1


def test_ros1_bag_with_int16_taxel_definition(tmp_path: Path) -> None:
    bag = tmp_path / "old.bag"
    (tactile, _, _), = write_bag(bag, kind="ros1", int16_taxels=True, seed=9)
    assert tactile.max() >= 32768  # the case that matters: counts above int16's range
    trial = read_rosbag(bag, TopicMap.load(_topics(tmp_path)))[0]
    np.testing.assert_array_equal(trial.tactile, tactile)


def test_several_ramps_in_one_bag_and_cli_import(tmp_path: Path, capsys) -> None:
    bag = tmp_path / "two.bag"
    expected = write_bag(bag, kind="ros1", ramps=2, seed=4)
    topics = _topics(tmp_path)
    ds = tmp_path / "ds"
    code = main(["import", "rosbag", str(bag), "--dataset", str(ds), "--topics", str(topics),
                 "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["imported"] == 2 and out["trials"] == ["two_01", "two_02"]
    # the foundation's dataset checks read them back (load validates every trial)
    assert main(["dataset", "info", str(ds), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert [t["steps"] for t in info["objects"]["rice_ball"]["trials"]] == [N_STEPS, N_STEPS]
    loaded = Dataset(ds).load("rice_ball", "two_02")
    np.testing.assert_array_equal(loaded.tactile, expected[1][0])
    assert loaded.extra["source"]["format"] == "rosbag"
    # importing the same bag again is refused as a whole (ids exist)
    assert main(["import", "rosbag", str(bag), "--dataset", str(ds), "--topics",
                 str(topics)]) == 2


def test_bad_topics_and_missing_topic_name_the_problem(tmp_path: Path) -> None:
    bag = tmp_path / "b.bag"
    write_bag(bag, kind="ros1")
    with pytest.raises(InputError, match=r"force\.topic"):
        read_rosbag(bag, TopicMap.load(_topics(tmp_path, force={"topic": "/nope"})))
    with pytest.raises(InputError, match=r"tactile\.right_sensor"):
        TopicMap.from_json({"tactile": {"topic": "/x", "left_sensor": 1, "right_sensor": 1},
                            "force": "/f", "steps": "/s"})
    with pytest.raises(InputError, match="steps"):
        TopicMap.from_json({"tactile": "/x", "force": "/f"})
    with pytest.raises(InputError, match="sensor_pos"):
        read_rosbag(bag, TopicMap.load(_topics(
            tmp_path, tactile={"topic": "/xServTopic", "left_sensor": 3, "right_sensor": 2})))
    not_bag = tmp_path / "junk.bag"
    not_bag.write_bytes(b"not a bag")
    with pytest.raises(InputError, match="cannot open"):
        read_rosbag(not_bag, TopicMap.load(_topics(tmp_path)))


def test_a_force_scaled_away_from_newtons_is_refused(tmp_path: Path) -> None:
    # "scale": 1000 (a wrong unit conversion) imported forces up to 1392 "N" without a word
    bag = tmp_path / "ramp.bag"
    write_bag(bag, kind="ros1")
    topics = TopicMap.load(_topics(tmp_path, force={"topic": "/grip_force", "scale": 1000}))
    with pytest.raises(InputError, match=r"ramp\.bag#ramp: force_N=.*is 993 times their "
                                         r"commanded force_steps_N.*in mN\? divide by 1000"):
        read_rosbag(bag, topics)
