"""Import grasp trials from ROS bags (ROS 1 ``.bag``, ROS 2 ``.db3`` / ``.mcap``) with rosbags.

A topics file (JSON) says which topic carries what::

    {"format_version": 1,
     "object": "rice_ball",                     # optional; --object overrides
     "tactile": {"topic": "/xServTopic", "left_sensor": 1, "right_sensor": 2},
     "force":   {"topic": "/grip_force", "field": "data"},
     "steps":   {"topic": "/force_step"},
     "camera":  {"topic": "/hand_camera/image_raw"},   # optional
     "force_steps_N": [0.1, 0.2, ..., 1.4],            # optional, default 0.1..1.4
     "time": "bag",                                    # or "header"
     "final_step_max_duration": 1.5,                   # optional, see below; null = off
     "release_force_fraction": 0.5,                    # optional, see below; null = off
     "header_offset_tolerance_s": 0.2}                 # optional, see below

Any other key, at the top or in a section, is refused (a misspelt key would be ignored).
A topic recorded from several publishers (ROS 1 stores one connection each) is read whole.

- ``tactile``: ``xela_server_ros/SensStream`` (ROS 1) or ``xela_server_ros2/msg/SensStream``
  (ROS 2), the message XELA's ROS node publishes on ``/xServTopic``: ``SensorFull[] sensors``,
  each with ``uint8 sensor_pos`` and ``Taxel[] taxels`` (``uint16 x, y, z`` raw counts, taxel
  1 top left, row by row). The definitions are registered from their ``.msg`` text below,
  because ROS 2 ``.db3`` bags do not carry them (a ROS 1 bag's own definitions are used; one
  that declares ``Taxel`` as ``int16`` gets its negative counts read back as uint16).
  ``left_sensor`` / ``right_sensor`` pick the fingertips by ``sensor_pos``.
- ``force``: ``std_msgs/Float64`` or ``Float32`` (``field`` ``"data"``) or
  ``geometry_msgs/WrenchStamped`` (``field`` ``"norm"`` = |wrench.force|, the default, or
  ``"wrench.force.x"``/``y``/``z``); ``"scale"`` multiplies, ``"abs": true`` takes |f|.
- ``steps``: force-step markers. An integer message (``std_msgs/Int8..Int64``,
  ``UInt8..UInt64``) is the step index; a ``Float32``/``Float64`` is the commanded force,
  mapped to the nearest force step (it must lie within a quarter step of it). A marker off
  the ladder -- a negative index, or a commanded force a quarter step or more below the
  first force step or above the last (e.g. the 0 N release command after a ramp) -- means
  "no step": it ends the current ramp, and tactile samples until the next marker on the
  ladder are dropped. A commanded force between two rungs, a quarter step or more from both
  (halfway included: another ladder), is an error, and so is an integer index past the last
  force step (indices count from 0). A marker lower than the previous one
  starts a new trial, so one bag may hold several ramps; one higher by more than one step
  (a step without a tactile sample: a lost marker, or a step shorter than the tactile
  period) is an error naming the step. ``steps`` may name the ``force`` topic: a gripper
  that measures no force can log its commanded force once, as both (the force is then the
  command, not a measurement). The tactile and camera topics cannot be shared.
- ``camera``: ``sensor_msgs/Image`` (``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``, ``mono8``) or
  ``sensor_msgs/CompressedImage`` (JPEG or PNG), written to the trial's ``camera.mp4``. A
  configured camera topic with no frame inside a ramp is an error (leave ``camera`` out to
  import without video).

Each tactile message is one sample. Its force is the newest force message at or before it
and its step the newest marker at or before it (samples before the first marker or force are
dropped). Every step but the last of a ramp ends at the next marker. XELA publishes
continuously, so the last step is ended, at the earliest of:

- an off-ladder marker (the release command), or the end of the bag;
- ``final_step_max_duration`` (default :data:`FINAL_STEP_MAX_DURATION`, 1.5) times the
  ramp's median step duration after the last step's first sample (only when the ramp has at
  least two steps before it is cut; step durations are measured between the first samples
  of consecutive steps);
- the first sample at which the measured force, having reached ``release_force_fraction``
  (default :data:`RELEASE_FORCE_FRACTION`, 0.5) times the first force step
  (``force_steps_N[0]``) during the last step, falls below it again (the gripper opened).

Times are the bag's receive times. ``"time": "header"`` uses ``header.stamp`` where the
message has one (camera images, ``WrenchStamped``); XELA's ``SensStream`` and the
``std_msgs`` messages have none and stay on receive time, so each stamped topic's median
``header.stamp`` minus receive time must lie within ``header_offset_tolerance_s`` (default
:data:`HEADER_OFFSET_TOLERANCE_S`, 0.2 s, which allows for camera and transport latency);
a larger offset (unsynchronised clocks, or stamps left at 0) is an error naming the topic
and the offset. Times are shifted so that each trial starts at 0 s; camera frame times
share that shift.

Memory is bounded by the ramps, not by the length of the bag. A first pass deserialises
every tactile, force and marker message (so a malformed one anywhere is refused) but keeps
of a tactile message only its time, receive time and ordinal (24 bytes); the samples of the
ramps are chosen from these, and a second pass over the same messages, in the same order,
deserialises only those, found by ordinal, into each trial's preallocated (N, 2, 16, 3)
array. Camera frames are decoded and encoded one at a time; only their times (8 bytes a
frame, 16 on the header clock, which keeps each stamp's offset too) are held. rosbags' ROS 1
reader keeps its own index of every message (about 170 bytes each).
"""

from __future__ import annotations

import json
import math
import tempfile
from array import array
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np

from graspstate.data.camera import write_mp4
from graspstate.data.tabular import read_text
from graspstate.data.trial import DEFAULT_FORCE_STEPS_N, Trial, check_force_scale, check_name
from graspstate.errors import InputError

TOPICS_FORMAT_VERSION = 1
#: The last step of a ramp ends at most this many median step durations after it starts.
FINAL_STEP_MAX_DURATION = 1.5
#: ... or when the measured force falls below this fraction of the first force step.
RELEASE_FORCE_FRACTION = 0.5
#: Largest accepted |median(header.stamp - receive time)| of a topic with ``"time": "header"``.
HEADER_OFFSET_TOLERANCE_S = 0.2

_TAXEL = "uint16 x\nuint16 y\nuint16 z\n"
_FORCES = "float32 x\nfloat32 y\nfloat32 z\n"
_SENSOR_FULL = ("uint32 message\nfloat64 time\nstring model\nuint8 sensor_pos\n"
                "Taxel[] taxels\nForces[] forces\n")
_SENS_STREAM = "SensorFull[] sensors\n"
XELA_PACKAGES = ("xela_server_ros", "xela_server_ros2")


def xela_message_definitions() -> dict[str, str]:
    """The XELA ROS messages as .msg text, for both the ROS 1 and the ROS 2 package names."""
    out: dict[str, str] = {}
    for pkg in XELA_PACKAGES:
        out[f"{pkg}/msg/Taxel"] = _TAXEL
        out[f"{pkg}/msg/Forces"] = _FORCES
        out[f"{pkg}/msg/SensorFull"] = _SENSOR_FULL
        out[f"{pkg}/msg/SensStream"] = _SENS_STREAM
    return out


def make_typestore(store: str = "ROS2_HUMBLE") -> Any:
    """A rosbags typestore with the standard messages plus XELA's, registered from .msg text."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    typestore = get_typestore(getattr(Stores, store))
    types: dict[str, Any] = {}
    for name, text in xela_message_definitions().items():
        types.update(get_types_from_msg(text, name))
    typestore.register(types)
    return typestore


INT_TYPES = {f"std_msgs/msg/{t}" for t in
             ("Int8", "Int16", "Int32", "Int64", "UInt8", "UInt16", "UInt32", "UInt64")}
FLOAT_TYPES = {"std_msgs/msg/Float32", "std_msgs/msg/Float64"}
WRENCH_TYPES = {"geometry_msgs/msg/WrenchStamped"}
IMAGE_TYPES = {"sensor_msgs/msg/Image"}
COMPRESSED_TYPES = {"sensor_msgs/msg/CompressedImage"}
XELA_TYPES = {f"{pkg}/msg/SensStream" for pkg in XELA_PACKAGES}
#: The keys a topics file may hold, at the top and in each section (a typo is refused).
TOPICS_KEYS = {"format_version", "object", "trial_id", "tactile", "force", "steps", "camera",
               "force_steps_N", "time", "final_step_max_duration", "release_force_fraction",
               "header_offset_tolerance_s"}
SECTION_KEYS = {"tactile": {"topic", "left_sensor", "right_sensor"},
                "force": {"topic", "field", "scale", "abs"}, "steps": {"topic"},
                "camera": {"topic"}}


@dataclass(frozen=True)
class TopicMap:
    """A parsed topics file."""

    tactile_topic: str
    left_sensor: int
    right_sensor: int
    force_topic: str
    force_field: str | None
    force_scale: float
    force_abs: bool
    steps_topic: str
    camera_topic: str | None
    force_steps_N: tuple[float, ...]
    time_source: str
    object: str | None
    trial_id: str | None
    final_step_max_duration: float | None = FINAL_STEP_MAX_DURATION
    release_force_fraction: float | None = RELEASE_FORCE_FRACTION
    header_offset_tolerance_s: float = HEADER_OFFSET_TOLERANCE_S

    @classmethod
    def from_json(cls, doc: Any, *, file: str | Path | None = None) -> TopicMap:
        if not isinstance(doc, dict):
            raise InputError("the topics file must hold a JSON object", file=file)
        unknown = sorted(set(doc) - TOPICS_KEYS)
        if unknown:
            raise InputError("unknown field", file=file, field=unknown[0])
        version = doc.get("format_version", TOPICS_FORMAT_VERSION)
        if version != TOPICS_FORMAT_VERSION:
            raise InputError(f"this graspstate reads format_version {TOPICS_FORMAT_VERSION}",
                             file=file, field="format_version", value=version)

        def section(name: str, required: bool) -> dict[str, Any] | None:
            value = doc.get(name)
            if value is None:
                if required:
                    raise InputError("missing section", file=file, field=name)
                return None
            if isinstance(value, str):
                value = {"topic": value}
            if not isinstance(value, dict) or not isinstance(value.get("topic"), str) \
                    or not value["topic"]:
                raise InputError("needs a 'topic' string", file=file, field=f"{name}.topic",
                                 value=value, has_value=True)
            unknown = sorted(set(value) - SECTION_KEYS[name])
            if unknown:
                raise InputError("unknown field", file=file, field=f"{name}.{unknown[0]}")
            return value

        tactile = section("tactile", True)
        force = section("force", True)
        steps = section("steps", True)
        camera = section("camera", False)
        assert tactile is not None and force is not None and steps is not None
        # force and steps may share a topic (the commanded force, when the gripper measures
        # none); the tactile and camera topics carry other message types
        for name, other in (("force", force), ("steps", steps), ("camera", camera)):
            if other is not None and other["topic"] == tactile["topic"]:
                raise InputError("is the tactile topic; it carries XELA messages only",
                                 file=file, field=f"{name}.topic", value=other["topic"])
        for name, other in (("force", force), ("steps", steps)):
            if camera is not None and other["topic"] == camera["topic"]:
                raise InputError("is the camera topic; it carries images only", file=file,
                                 field=f"{name}.topic", value=other["topic"])
        sensors = []
        for key, default in (("left_sensor", 1), ("right_sensor", 2)):
            value = tactile.get(key, default)
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 255:
                raise InputError("must be a XELA sensor_pos 0..255", file=file,
                                 field=f"tactile.{key}", value=value, has_value=True)
            sensors.append(value)
        if sensors[0] == sensors[1]:
            raise InputError("left and right are the same sensor", file=file,
                             field="tactile.right_sensor", value=sensors[1])
        force_field = force.get("field")
        if force_field is not None and force_field not in (
                "data", "norm", "wrench.force.x", "wrench.force.y", "wrench.force.z"):
            raise InputError("must be data, norm or wrench.force.x|y|z", file=file,
                             field="force.field", value=force_field)
        scale = force.get("scale", 1.0)
        if isinstance(scale, bool) or not isinstance(scale, int | float) \
                or not math.isfinite(scale) or scale == 0:
            raise InputError("must be a finite non-zero number", file=file,
                             field="force.scale", value=scale, has_value=True)
        force_abs = force.get("abs", False)
        if not isinstance(force_abs, bool):
            raise InputError("must be true or false", file=file, field="force.abs",
                             value=force_abs, has_value=True)
        steps_n = doc.get("force_steps_N", list(DEFAULT_FORCE_STEPS_N))
        if not isinstance(steps_n, list) or not steps_n or not all(
                isinstance(f, int | float) and not isinstance(f, bool) for f in steps_n):
            raise InputError("must be a list of numbers", file=file, field="force_steps_N",
                             value=steps_n, has_value=True)
        time_source = doc.get("time", "bag")
        if time_source not in ("bag", "header"):
            raise InputError("must be 'bag' or 'header'", file=file, field="time",
                             value=time_source)
        obj = doc.get("object")
        if obj is not None:
            check_name(obj, file, "object")
        tid = doc.get("trial_id")
        if tid is not None:
            check_name(tid, file, "trial_id")

        def number(key: str, default: float, low: float, nullable: bool) -> float | None:
            value = doc.get(key, default)
            if value is None and nullable:
                return None
            if isinstance(value, bool) or not isinstance(value, int | float) \
                    or not math.isfinite(value) or value < low:
                raise InputError(f"must be a number >= {low:g}" + (" or null" if nullable
                                                                   else ""),
                                 file=file, field=key, value=value, has_value=True)
            return float(value)

        max_duration = number("final_step_max_duration", FINAL_STEP_MAX_DURATION, 1.0, True)
        fraction = number("release_force_fraction", RELEASE_FORCE_FRACTION, 0.0, True)
        tolerance = number("header_offset_tolerance_s", HEADER_OFFSET_TOLERANCE_S, 0.0, False)
        assert tolerance is not None
        return cls(tactile_topic=tactile["topic"], left_sensor=sensors[0],
                   right_sensor=sensors[1], force_topic=force["topic"], force_field=force_field,
                   force_scale=float(scale), force_abs=force_abs,
                   steps_topic=steps["topic"],
                   camera_topic=camera["topic"] if camera else None,
                   force_steps_N=tuple(float(f) for f in steps_n), time_source=time_source,
                   object=obj, trial_id=tid, final_step_max_duration=max_duration,
                   release_force_fraction=fraction, header_offset_tolerance_s=tolerance)

    @classmethod
    def load(cls, path: str | Path) -> TopicMap:
        path = Path(path)
        try:
            doc = json.loads(read_text(path))  # UTF-8, a byte-order mark dropped
        except json.JSONDecodeError as exc:
            raise InputError(f"invalid JSON at line {exc.lineno}: {exc.msg}", file=path) from exc
        return cls.from_json(doc, file=path)


# ----------------------------------------------------------------- decoding
def _header_ns(msg: Any) -> int | None:
    """``header.stamp`` in ns, or None when the message has no header."""
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return None
    sec = getattr(stamp, "sec", None)
    nsec = getattr(stamp, "nanosec", None)
    if sec is None:  # ROS 1 style
        sec, nsec = getattr(stamp, "secs", 0), getattr(stamp, "nsecs", 0)
    return int(sec) * 1_000_000_000 + int(nsec or 0)


def _stamp_ns(msg: Any, bag_ns: int, source: str) -> tuple[int, int | None]:
    """(time on the chosen clock, header stamp minus receive time or None): ``header.stamp``
    with ``"time": "header"`` where the message has one, else the receive time."""
    stamp = _header_ns(msg) if source == "header" else None
    return (int(bag_ns), None) if stamp is None else (stamp, stamp - int(bag_ns))


def _check_header_offset(offsets_ns: Sequence[int], topic: str, role: str,
                         topics: TopicMap, where: str) -> None:
    """Refuse a header-stamped topic whose stamps are off the bag's receive-time clock."""
    if not offsets_ns:
        return
    median_s = float(np.median(np.asarray(offsets_ns, dtype=np.int64))) / 1e9
    tol = topics.header_offset_tolerance_s
    if abs(median_s) > tol:
        raise InputError(
            f"with \"time\": \"header\" this topic's header.stamp is {median_s:+.3f} s from "
            f"the bag's receive time (median over {len(offsets_ns)} messages; tolerance "
            f"header_offset_tolerance_s={tol:g} s), but the tactile stream has no header and "
            "stays on receive time: the clocks disagree (unsynchronised machines, or stamps "
            "not filled in); sync the clocks or use \"time\": \"bag\"",
            file=where, field=f"{role}.topic", value=topic)


def _fingertip_sensors(msg: Any, left: int, right: int, *, where: str) -> tuple[Any, Any]:
    """The (left, right) ``SensorFull`` of one SensStream message, each checked to be there
    with the 16 taxels of a uSkin 4x4 fingertip."""
    by_pos = {int(s.sensor_pos): s for s in msg.sensors}
    found = []
    for pos in (left, right):
        sensor = by_pos.get(pos)
        if sensor is None:
            raise InputError(f"no sensor with sensor_pos {pos} (present: {sorted(by_pos)})",
                             file=where, field="tactile.sensor_pos", value=pos)
        if len(sensor.taxels) != 16:
            raise InputError("a uSkin 4x4 fingertip has 16 taxels", file=where,
                             field=f"sensor_pos {pos}.taxels", value=len(sensor.taxels))
        found.append(sensor)
    return found[0], found[1]


def xela_fingertips(msg: Any, left: int, right: int, *, where: str,
                    out: np.ndarray | None = None) -> np.ndarray:
    """(2, 16, 3) raw counts of the (left, right) sensors of one SensStream message, as
    float64; written into ``out`` (a (2, 16, 3) float64 view, e.g. a row of a trial's
    preallocated array) when given."""
    sensors = _fingertip_sensors(msg, left, right, where=where)
    if out is None:
        out = np.empty((2, 16, 3), dtype=np.float64)
    for finger, sensor in enumerate(sensors):
        out[finger] = [(t.x, t.y, t.z) for t in sensor.taxels]
    # Some xela_server_ros builds declare Taxel as int16 (the sensor sends 16-bit unsigned
    # counts): a bag written with that definition stores counts >= 32768 as negatives.
    # The bytes are the same, so read them back as the uint16 they are.
    np.add(out, 65536.0, out=out, where=out < 0)
    return out


def force_value(msg: Any, msgtype: str, field: str | None, *, where: str) -> float:
    if msgtype in FLOAT_TYPES:
        if field not in (None, "data"):
            raise InputError(f"{msgtype} has only 'data'", file=where, field="force.field",
                             value=field)
        return float(msg.data)
    if msgtype in WRENCH_TYPES:
        f = msg.wrench.force
        if field in (None, "norm"):
            return math.sqrt(f.x * f.x + f.y * f.y + f.z * f.z)
        if field in ("wrench.force.x", "wrench.force.y", "wrench.force.z"):
            return float(getattr(f, field[-1]))
        raise InputError("WrenchStamped takes norm or wrench.force.x|y|z", file=where,
                         field="force.field", value=field)
    raise InputError("force must be std_msgs/Float64|Float32 or geometry_msgs/WrenchStamped",
                     file=where, field="force.msgtype", value=msgtype)


def step_index(msg: Any, msgtype: str, force_steps_N: Sequence[float], *, where: str,
               topic: str = "steps") -> int | None:
    """The force-step index of a marker, or None for a marker off the ladder ("no step")."""
    if msgtype in INT_TYPES:
        k = int(msg.data)
        if k >= len(force_steps_N):
            raise InputError(f"step index on {topic} is beyond force_steps_N (step indices "
                             f"0..{len(force_steps_N) - 1}, counted from 0)", file=where,
                             field="steps.data", value=k)
        return k if k >= 0 else None
    if msgtype in FLOAT_TYPES:
        value = float(msg.data)
        steps = np.asarray(force_steps_N)
        half = (float(np.min(np.diff(steps))) / 2) if steps.size > 1 else abs(steps[0]) / 2
        if not math.isfinite(value):
            raise InputError(f"commanded force on {topic} is not finite", file=where,
                             field="steps.data", value=value)
        if value <= steps.min() - half / 2 or value >= steps.max() + half / 2:
            return None  # below the first step or above the last: a release / other command
        k = int(np.argmin(np.abs(steps - value)))
        # a commanded force is a rung (float32 rounding aside); one a quarter step or more
        # off, halfway between two included, belongs to another ladder
        if abs(steps[k] - value) >= half / 2:
            raise InputError(f"commanded force on {topic} is between force steps, not "
                             f"within a quarter step of any (force_steps_N "
                             f"{[float(f) for f in steps]}): another ladder, or a measured "
                             "force? Step markers carry the commanded force or the step "
                             "index", file=where, field="steps.data", value=value)
        return k
    raise InputError("step markers must be std_msgs integers or Float32/Float64", file=where,
                     field="steps.msgtype", value=msgtype)


def decode_image(msg: Any, msgtype: str, *, where: str) -> np.ndarray:
    """RGB (H, W, 3) uint8 from a sensor_msgs Image or CompressedImage."""
    if msgtype in IMAGE_TYPES:
        enc = str(msg.encoding).lower()
        channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}.get(enc)
        if channels is None:
            raise InputError("unsupported image encoding (rgb8, bgr8, rgba8, bgra8, mono8)",
                             file=where, field="camera.encoding", value=msg.encoding)
        h, w, step = int(msg.height), int(msg.width), int(msg.step)
        buf = np.frombuffer(np.asarray(msg.data, dtype=np.uint8).tobytes(), dtype=np.uint8)
        if step < w * channels or buf.size < h * step:
            raise InputError("image data is shorter than height x step", file=where,
                             field="camera.data", value=buf.size)
        img = buf[: h * step].reshape(h, step)[:, : w * channels].reshape(h, w, channels)
        if enc == "mono8":
            return np.repeat(img, 3, axis=2)
        if enc.startswith("bgr"):
            img = img[:, :, [2, 1, 0]]
        return np.ascontiguousarray(img[:, :, :3])
    if msgtype in COMPRESSED_TYPES:
        import av

        data = np.asarray(msg.data, dtype=np.uint8).tobytes()
        fmt = str(msg.format).lower()
        codec_name = "png" if "png" in fmt or data[:4] == b"\x89PNG" else "mjpeg"
        try:
            codec = av.CodecContext.create(codec_name, "r")
            frames = codec.decode(av.Packet(data))
            if not frames:
                frames = codec.decode(None)
        except av.error.FFmpegError as exc:
            raise InputError(f"cannot decode {codec_name} image: {exc}", file=where,
                             field="camera.data") from exc
        if not frames:
            raise InputError(f"no image in the {codec_name} data", file=where,
                             field="camera.data")
        return frames[0].to_ndarray(format="rgb24")
    raise InputError("camera must be sensor_msgs/Image or CompressedImage", file=where,
                     field="camera.msgtype", value=msgtype)


# ------------------------------------------------------------------ reading
@dataclass
class _Segment:
    """One ramp's samples, in time order: their times (ns, chosen clock), forces, step
    indices and message ordinals (the tactile message's position in the first pass over the
    bag); ``tactile`` (N, 2, 16, 3) float64 is read for these samples only, by
    :func:`_read_kept_tactile`, once the ramp's last step has been ended."""

    start_ns: int
    end_ns: int
    times_ns: np.ndarray  # int64
    forces: np.ndarray    # float64
    steps: np.ndarray     # int64
    ordinals: np.ndarray  # int64
    receive_ns: np.ndarray  # int64, the bag's receive time, to check the second read
    tactile: np.ndarray | None = None
    final_cut: dict[str, Any] | None = None  # how the last step was ended, if it was cut


def read_rosbag(bag: str | Path, topics: TopicMap, *, object_name: str | None = None,
                trial_id: str | None = None, camera_dir: str | Path | None = None
                ) -> list[Trial]:
    """The trials in one bag (one per ramp), validated; cameras written under ``camera_dir``."""
    from rosbags.highlevel import AnyReader

    bag = Path(bag)
    where = str(bag)
    obj = object_name or topics.object
    if obj is None:
        raise InputError("no object name: give --object or 'object' in the topics file",
                         file=bag, field="object")
    check_name(obj, bag, "object")
    base_id = trial_id or topics.trial_id or _safe_id(bag)
    if not bag.exists():
        raise InputError("bag not found", file=bag)
    try:
        reader_cm = AnyReader([bag], default_typestore=make_typestore())
        reader = reader_cm.__enter__()
    except Exception as exc:  # rosbags raises its own errors for unreadable bags
        raise InputError(f"cannot open as a ROS bag: {type(exc).__name__}: {exc}",
                         file=bag) from exc
    try:
        _register_bag_types(reader)
        conns: dict[str, list[Any]] = {}  # ROS 1 records one connection per publisher
        for c in reader.connections:
            conns.setdefault(c.topic, []).append(c)
        needed = {"tactile": topics.tactile_topic, "force": topics.force_topic,
                  "steps": topics.steps_topic}
        if topics.camera_topic:
            needed["camera"] = topics.camera_topic
        for role, topic in needed.items():
            if topic not in conns:
                raise InputError(f"topic not in the bag (topics: {sorted(conns)[:12]})",
                                 file=bag, field=f"{role}.topic", value=topic)
        for c in conns[topics.tactile_topic]:
            if _norm_type(c.msgtype) not in XELA_TYPES:
                raise InputError("tactile must be xela_server_ros/SensStream", file=bag,
                                 field="tactile.msgtype", value=c.msgtype)
        segments = _scan(reader, conns, topics, where)
        if not segments:
            raise InputError("no tactile sample after both a force reading and a step marker",
                             file=bag, field="tactile.topic", value=topics.tactile_topic)
        offsets = (0, 0)  # least and greatest camera header.stamp - receive time
        if topics.camera_topic and topics.time_source == "header":
            # the stamps' clock is checked before any video is written; on bag time the
            # frame times are needed only to explain a ramp without frames
            _, offsets = _camera_times(reader, conns[topics.camera_topic], topics, where)
        trials = []
        cam_root = Path(camera_dir) if camera_dir is not None else Path(
            tempfile.mkdtemp(prefix="graspstate-rosbag-"))
        for i, seg in enumerate(segments):
            tid = base_id if len(segments) == 1 else f"{base_id}_{i + 1:02d}"
            camera_path = None
            if topics.camera_topic:
                camera_path = _write_segment_video(reader, conns[topics.camera_topic], seg,
                                                   topics, cam_root / f"{obj}-{tid}.mp4", where,
                                                   offsets)
                if camera_path is None:
                    frame_ns, _ = _camera_times(reader, conns[topics.camera_topic], topics,
                                                where)
                    span = (f"its {frame_ns.size} frames span {frame_ns[0] / 1e9:.3f}.."
                            f"{frame_ns[-1] / 1e9:.3f} s" if frame_ns.size
                            else "it has no messages")
                    raise InputError(
                        f"no camera frame inside trial {tid} ({seg.start_ns / 1e9:.3f}.."
                        f"{seg.end_ns / 1e9:.3f} s on the {topics.time_source} clock; {span}); "
                        "leave 'camera' out of the topics file to import without video",
                        file=bag, field="camera.topic", value=topics.camera_topic)
            trials.append(_segment_trial(seg, obj, tid, topics, camera_path, bag))
        return trials
    finally:
        reader_cm.__exit__(None, None, None)


def _register_bag_types(reader: Any) -> None:
    """Make sure XELA's types are known even when a bag's own definitions are partial."""
    typestore = getattr(reader, "typestore", None)
    if typestore is None:
        return
    from rosbags.typesys import get_types_from_msg

    missing: dict[str, Any] = {}
    for name, text in xela_message_definitions().items():
        if name not in typestore.fielddefs:
            missing.update(get_types_from_msg(text, name))
    if missing:
        typestore.register(missing)


def _norm_type(msgtype: str) -> str:
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[-1]}" if len(parts) == 2 else msgtype


def _scan(reader: Any, conns: dict[str, list[Any]], topics: TopicMap, where: str
          ) -> list[_Segment]:
    """Read the three streams, then give each tactile sample the newest force and step
    marker at or before its time (on the chosen clock), cut ramps where the step drops or an
    off-ladder marker arrives, end each ramp's last step (see the module docstring), and
    read the tactile counts of the samples kept.

    Memory is bounded by the kept samples, not by the bag: this first pass keeps, of each
    tactile message, only its time and its ordinal (its position among the messages read);
    every message is still deserialised and its fingertips checked, so a malformed message
    anywhere in the bag is refused as before. The counts of the kept samples are read by a
    second pass over the same messages (:func:`_read_kept_tactile`)."""
    # each connection once: force and steps may share a topic (a commanded-force topic)
    wanted = list({id(c): c for topic in (topics.tactile_topic, topics.force_topic,
                                          topics.steps_topic) for c in conns[topic]}.values())
    force_t, force_v = array("q"), array("d")
    marker_t, marker_k = array("q"), array("q")  # step index, -1 for "no step"
    tactile_t, tactile_ord, tactile_bag = array("q"), array("q"), array("q")
    offsets: dict[str, array[int]] = {}
    kinds = {c.msgtype: _norm_type(c.msgtype) for c in wanted}  # once, not per message
    for n, (conn, bag_ns, raw) in enumerate(reader.messages(connections=wanted)):
        msg = reader.deserialize(raw, conn.msgtype)
        t_ns, offset = _stamp_ns(msg, bag_ns, topics.time_source)
        if offset is not None:
            offsets.setdefault(conn.topic, array("q")).append(offset)
        if conn.topic == topics.force_topic:
            value = force_value(msg, kinds[conn.msgtype], topics.force_field, where=where)
            value *= topics.force_scale
            force_t.append(t_ns)
            force_v.append(abs(value) if topics.force_abs else value)
        if conn.topic == topics.steps_topic:  # also when it is the force topic
            k = step_index(msg, kinds[conn.msgtype], topics.force_steps_N, where=where,
                           topic=conn.topic)
            marker_t.append(t_ns)
            marker_k.append(-1 if k is None else k)
        if conn.topic == topics.tactile_topic:
            # checked now, read (if kept) in the second pass
            _fingertip_sensors(msg, topics.left_sensor, topics.right_sensor, where=where)
            tactile_t.append(t_ns)
            tactile_ord.append(n)
            tactile_bag.append(int(bag_ns))
    for role, topic in (("tactile", topics.tactile_topic), ("force", topics.force_topic),
                        ("steps", topics.steps_topic)):
        _check_header_offset(offsets.get(topic, ()), topic, role, topics, where)
    for role, topic, got in (("tactile", topics.tactile_topic, tactile_t),
                             ("force", topics.force_topic, force_t),
                             ("steps", topics.steps_topic, marker_t)):
        if not got:
            raise InputError("no messages on this topic in the bag", file=where,
                             field=f"{role}.topic", value=topic)
    # sorted by the chosen clock; stable, so messages with the same time keep bag order
    f_t, (f_v,) = _by_time(force_t, (force_v, np.float64))
    m_t, (m_k,) = _by_time(marker_t, (marker_k, np.int64))
    s_t, (s_ord, s_bag) = _by_time(tactile_t, (tactile_ord, np.int64),
                                   (tactile_bag, np.int64))
    del force_t, force_v, marker_t, marker_k, tactile_t, tactile_ord, tactile_bag, offsets
    segments = _segments(s_t, s_ord, s_bag, f_t, f_v, m_t, m_k, topics, where)
    del s_t, s_ord, s_bag, f_t, f_v, m_t, m_k
    for seg in segments:
        _end_final_step(seg, topics, where)
    _read_kept_tactile(reader, wanted, segments, topics, where)
    return segments


def _by_time(times: array[int], *columns: tuple[array[Any], type]
             ) -> tuple[np.ndarray, list[np.ndarray]]:
    """``times`` (int64 ns) sorted, stably, and each column (its values, dtype) in the same
    order, as NumPy arrays."""
    t = np.frombuffer(times, dtype=np.int64)
    order = np.argsort(t, kind="stable")
    return t[order], [np.frombuffer(values, dtype=dtype)[order] for values, dtype in columns]


def _segments(s_t: np.ndarray, s_ord: np.ndarray, s_bag: np.ndarray, f_t: np.ndarray,
              f_v: np.ndarray, m_t: np.ndarray, m_k: np.ndarray, topics: TopicMap,
              where: str) -> list[_Segment]:
    """The ramps, before their last step is ended: which tactile samples are kept and to
    which ramp each belongs, from the samples' times ``s_t`` (sorted, with their message
    ordinals ``s_ord`` and receive times ``s_bag``), the sorted force times and values and
    the sorted marker times and step indices (-1 = off the ladder).

    A sample's force and step are the newest at or before it; samples before the first
    force or marker are dropped. Among the others (in time order), a ramp is ended by a
    sample under an off-ladder marker (itself dropped), by a sample with an off-ladder
    marker between its marker and the previous sample's (a release no sample fell under),
    and by a step lower than the previous sample's; within a ramp a sample at the same time
    as the previous one is dropped (time strictly increasing), and a step more than one
    above the previous sample's is an error."""
    fi = np.searchsorted(f_t, s_t, side="right") - 1   # newest force at or before
    mi = np.searchsorted(m_t, s_t, side="right") - 1   # newest marker at or before
    valid = np.flatnonzero((fi >= 0) & (mi >= 0))
    if not valid.size:
        return []
    m = mi[valid]
    step = m_k[m]
    # off-ladder markers up to each marker, to see one that no tactile sample fell after
    off_before = np.cumsum(m_k < 0)[m]
    released = np.r_[False, off_before[1:] != off_before[:-1]]
    lower = np.r_[False, (step[:-1] >= 0) & (step[1:] < step[:-1])]
    ramp = np.cumsum((step < 0) | released | lower)  # a new number after each break
    cand = np.flatnonzero(step >= 0)  # under a step of the ladder
    if not cand.size:
        return []
    c_ramp, c_step = ramp[cand], step[cand]
    c_sample = valid[cand]
    c_t = s_t[c_sample]
    same = np.r_[False, c_ramp[1:] == c_ramp[:-1]]  # in the ramp of the sample before
    gaps = np.flatnonzero(same & np.r_[False, c_step[1:] > c_step[:-1] + 1])
    if gaps.size:
        j = int(gaps[0])
        before, step_j, t_ns = int(c_step[j - 1]), int(c_step[j]), int(c_t[j])
        missing = before + 1
        raise InputError(
            f"no tactile sample under step {missing} "
            f"({topics.force_steps_N[missing]:g} N): the ramp goes from step "
            f"{before} to step {step_j} at {t_ns / 1e9:.3f} s on the "
            f"{topics.time_source} clock (a marker lost, or a step shorter than the "
            "tactile period); a trial's steps follow one another",
            file=where, field="steps.topic", value=topics.steps_topic)
    # the times are sorted, so a repeated stamp is one equal to the sample before
    keep = ~(same & np.r_[False, c_t[1:] == c_t[:-1]])
    k_ramp, k_step, k_sample = c_ramp[keep], c_step[keep], c_sample[keep]
    bounds = [*np.flatnonzero(np.r_[True, k_ramp[1:] != k_ramp[:-1]]).tolist(), k_ramp.size]
    segments = []
    for a, b in pairwise(bounds):
        rows = k_sample[a:b]
        times = s_t[rows]
        segments.append(_Segment(int(times[0]), int(times[-1]), times, f_v[fi[rows]],
                                 k_step[a:b].copy(), s_ord[rows], s_bag[rows]))
    return segments


def _end_final_step(seg: _Segment, topics: TopicMap, where: str) -> None:
    """Cut the samples after the ramp's last step is over (see the module docstring).

    The cut is recorded in ``seg.final_cut`` (the rule, the samples dropped, where the kept
    samples end). A measured force that rises again past the release threshold after a
    release is refused: it is another ramp that had no marker of its own (a repeated
    single-step marker), which the cut would otherwise drop without a word.
    """
    t = seg.times_ns
    steps = seg.steps
    starts = np.flatnonzero(np.r_[True, steps[1:] != steps[:-1]])  # first sample of a step
    last = int(starts[-1])
    end, rule = t.size, None
    if topics.final_step_max_duration is not None and starts.size >= 2:
        median_ns = float(np.median(np.diff(t[starts])))
        limit = t[last] + topics.final_step_max_duration * median_ns
        cut = int(np.searchsorted(t, limit, side="right"))
        if cut < end:
            end, rule = cut, "final_step_max_duration"
    if topics.release_force_fraction is not None:
        threshold = topics.release_force_fraction * topics.force_steps_N[0]
        f_all = seg.forces[last:]
        f = f_all[:end - last]
        reached = np.flatnonzero(f >= threshold)
        if reached.size:
            fell = np.flatnonzero(f[reached[0]:] < threshold)
            if fell.size:
                cut = last + int(reached[0]) + int(fell[0])
                # hysteresis: a release fluttering around the threshold is not a new grip
                rise = max(threshold, 0.9 * topics.force_steps_N[0])
                again = np.flatnonzero(f_all[cut - last:] >= rise)
                if again.size:
                    k = cut + int(again[0])
                    raise InputError(
                        f"the grip force falls below {threshold:g} N (released) at "
                        f"{(t[cut] - seg.start_ns) / 1e9:.3f} s and rises again at "
                        f"{(t[k] - seg.start_ns) / 1e9:.3f} s within one step marker: a "
                        "second ramp without markers of its own? Give each ramp markers "
                        "that start lower than the previous ramp's last, or publish an "
                        "off-ladder marker (e.g. 0 N) between ramps",
                        file=where, field="steps.topic", value=topics.steps_topic)
                if cut < end:
                    end, rule = cut, "release_force_fraction"
    if end < t.size:
        seg.final_cut = {"rule": rule, "samples_dropped": int(t.size - end),
                         "kept_until_s": float((t[end - 1] - seg.start_ns) / 1e9),
                         "recorded_until_s": float((t[-1] - seg.start_ns) / 1e9)}
        seg.times_ns, seg.forces, seg.steps = t[:end].copy(), seg.forces[:end].copy(), \
            steps[:end].copy()
        seg.ordinals, seg.receive_ns = seg.ordinals[:end].copy(), seg.receive_ns[:end].copy()
        seg.end_ns = int(seg.times_ns[-1])


def _read_kept_tactile(reader: Any, wanted: list[Any], segments: list[_Segment],
                       topics: TopicMap, where: str) -> None:
    """Fill each segment's ``tactile`` (N, 2, 16, 3) float64, preallocated, by reading the
    bag again and deserialising only the tactile messages at the segments' ordinals.

    The messages come in the same order as in the first pass (the same reader over the
    same connections), so a message is found by its ordinal, not by its time, which may
    repeat; its topic and receive time are checked against the first pass all the same."""
    targets: list[tuple[int, int, int]] = []  # (ordinal, segment, row), kept samples only
    for i, seg in enumerate(segments):
        seg.tactile = np.empty((seg.ordinals.size, 2, 16, 3), dtype=np.float64)
        targets.extend((o, i, row) for row, o in enumerate(seg.ordinals.tolist()))
    if not targets:
        return
    targets.sort()
    at = 0
    messages = reader.messages(connections=wanted)
    try:
        for n, (conn, bag_ns, raw) in enumerate(messages):
            if n != targets[at][0]:
                continue
            _, i, row = targets[at]
            seg = segments[i]
            if conn.topic != topics.tactile_topic or int(bag_ns) != int(seg.receive_ns[row]):
                raise InputError(
                    f"message {n} is not the tactile message read there before (topic "
                    f"{conn.topic}, received at {int(bag_ns)} ns): the bag changed while "
                    "it was read", file=where, field="tactile.topic",
                    value=topics.tactile_topic)
            assert seg.tactile is not None
            xela_fingertips(reader.deserialize(raw, conn.msgtype), topics.left_sensor,
                            topics.right_sensor, where=where, out=seg.tactile[row])
            at += 1
            if at == len(targets):
                return
    finally:
        close = getattr(messages, "close", None)
        if close is not None:
            close()
    raise InputError(f"the bag ended after {at} of the {len(targets)} tactile messages read "
                     "before: the bag changed while it was read", file=where,
                     field="tactile.topic", value=topics.tactile_topic)


def _segment_trial(seg: _Segment, obj: str, tid: str, topics: TopicMap,
                   camera_path: Path | None, bag: Path) -> Trial:
    steps = seg.steps
    steps = steps - steps[0] if steps[0] != 0 else steps  # a ramp logged from a later step
    t = (seg.times_ns - seg.start_ns) / 1e9
    assert seg.tactile is not None  # read by _read_kept_tactile
    trial = Trial(object=obj, trial_id=tid, time_s=t, force_N=seg.forces,
                  step=steps, tactile=seg.tactile, tactile_units="raw_counts",
                  force_steps_N=topics.force_steps_N[int(seg.steps[0]):],
                  notes=f"imported from ROS bag {bag.name}", camera_path=camera_path,
                  extra={"source": {"format": "rosbag", "bag": bag.name,
                                    "start_ns": int(seg.start_ns),
                                    "first_step": int(seg.steps[0]),
                                    "final_step_cut": seg.final_cut,
                                    "topics": {"tactile": topics.tactile_topic,
                                               "force": topics.force_topic,
                                               "steps": topics.steps_topic,
                                               "camera": topics.camera_topic}}})
    trial.validate(f"{bag}#{tid}")
    check_force_scale(trial, f"{bag}#{tid}")
    return trial


def _camera_times(reader: Any, conns: list[Any], topics: TopicMap, where: str
                  ) -> tuple[np.ndarray, tuple[int, int]]:
    """Sorted frame times (ns, on the chosen clock) and the least and greatest header.stamp
    minus receive time (0 for frames without a stamp); checks the header offset."""
    times = array("q")  # one int64 per frame; the images are not kept
    offsets = array("q")
    for c, bag_ns, raw in reader.messages(connections=conns):
        if topics.time_source == "header":
            t_ns, offset = _stamp_ns(reader.deserialize(raw, c.msgtype), bag_ns, "header")
            if offset is not None:
                offsets.append(offset)
        else:
            t_ns = int(bag_ns)
        times.append(t_ns)
    _check_header_offset(offsets, conns[0].topic, "camera", topics, where)
    spread = (min(offsets, default=0), max(offsets, default=0))
    if len(offsets) < len(times):
        spread = (min(spread[0], 0), max(spread[1], 0))
    return np.sort(np.frombuffer(times, dtype=np.int64)), spread


def _write_segment_video(reader: Any, conns: list[Any], seg: _Segment, topics: TopicMap,
                         path: Path, where: str, offsets: tuple[int, int]) -> Path | None:
    """The segment's frames as an MP4, or None without any. Only the frames received in
    the segment, widened by ``offsets`` (the camera's header.stamp - receive time range), are
    read: a bag of many ramps is not read again in full for each."""

    def frames() -> Iterator[tuple[float, np.ndarray]]:
        last_ms = -1
        for c, bag_ns, raw in reader.messages(connections=conns,
                                              start=max(0, seg.start_ns - offsets[1]),
                                              stop=seg.end_ns - offsets[0] + 1):
            msg = reader.deserialize(raw, c.msgtype)
            t_ns, _ = _stamp_ns(msg, bag_ns, topics.time_source)
            if t_ns < seg.start_ns or t_ns > seg.end_ns:
                continue
            ms = (t_ns - seg.start_ns) // 1_000_000
            if ms <= last_ms:
                continue
            last_ms = ms
            yield ms / 1000.0, decode_image(msg, _norm_type(c.msgtype), where=where)

    times: deque[float] = deque()

    def pixels() -> Iterator[np.ndarray]:
        for t, frame in frames():
            times.append(t)
            yield frame

    def frame_times() -> Iterator[float]:
        while times:
            yield times.popleft()

    try:
        write_mp4(path, pixels(), frame_times())
    except ValueError as exc:
        if "no frames" in str(exc):
            return None  # the camera topic has no frame inside this ramp
        raise
    return path


def _safe_id(path: Path) -> str:
    stem = path.name.split(".")[0] if path.is_file() else path.name
    cleaned = "".join(ch if (ch.isascii() and ch.isalnum()) or ch in "._-" else "_"
                      for ch in stem).lstrip("._-")
    return (cleaned or "bag")[:128]


__all__ = ["TopicMap", "decode_image", "force_value", "make_typestore", "read_rosbag",
           "step_index", "xela_fingertips", "xela_message_definitions"]
