"""ROS logs in and out with ``rosbags`` (pure Python, no ROS install).

Read: ROS 1 bags (``.bag``), ROS 2 bags (a directory with ``metadata.yaml``, sqlite3 or mcap
storage, or a lone ``.db3``) and MCAP files (``.mcap``) with ``sensor_msgs/LaserScan`` and,
optionally, ``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8, mono8) or
``sensor_msgs/CompressedImage`` (PNG, JPEG) messages. :func:`scans_with_images` yields each
scan with the image whose header stamp is nearest to the scan's, within ``max_dt`` s (images
are decoded only when paired; the log is read once, in log order, with a bounded buffer).

Write: :class:`LogWriter` writes a ``.bag`` (ROS 1), a ``.mcap`` file (ROS 2 CDR messages with
their definitions, what Foxglove opens) or, for any other name, a ROS 2 bag directory
(sqlite3 storage). It writes into a temporary folder beside the output and renames at the end:
a failure never leaves a half log and never replaces an existing one without ``force``.

Stamps are the messages' header stamps (integer ns, kept in ``LaserScan.meta['stamp_ns']``
so that the detections carry the exact stamp of their scan). A missing file, a file that is
not a log, a corrupt or truncated log, a missing topic or a topic of another type raise
:class:`RosLogError` naming the file, the topic and the rule (the CLI exits 2); a scan message
that breaks the LaserScan rules raises InvalidScanError naming file, topic and message index.
"""

from __future__ import annotations

import shutil
import sqlite3
import struct
import tempfile
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.errors import (
    InvalidImageError,
    InvalidScanError,
    OutputError,
    OutputExistsError,
    RlpfDockError,
    refuse_overwrite,
)
from rlpf.laserscan import LaserScan

SCAN_TYPE = "sensor_msgs/msg/LaserScan"
IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"
POSE_TYPE = "geometry_msgs/msg/PoseWithCovarianceStamped"
LOG_SUFFIXES = (".bag", ".mcap", ".db3")
ENCODINGS = {"rgb8": (3, (0, 1, 2)), "bgr8": (3, (2, 1, 0)), "rgba8": (4, (0, 1, 2)),
             "bgra8": (4, (2, 1, 0)), "mono8": (1, (0, 0, 0))}


class RosLogError(RlpfDockError, ValueError):
    """A ROS log that is missing, not a log, corrupt, or lacks the topic asked for."""


def log_kind(path) -> str | None:
    """'ros1' (.bag), 'mcap' (.mcap), 'ros2' (a bag directory or .db3), None otherwise."""
    p = Path(path)
    if p.suffix == ".bag":
        return "ros1"
    if p.suffix == ".mcap" and not p.is_dir():
        return "mcap"
    if p.suffix == ".db3" or (p.is_dir() and (p / "metadata.yaml").is_file()):
        return "ros2"
    return None


def is_ros_log(path) -> bool:
    return log_kind(path) is not None


def _parse_errors() -> tuple[type[BaseException], ...]:
    """What rosbags and its storages raise on a corrupt or truncated file."""
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as R1
    from rosbags.rosbag2 import ReaderError as R2
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    return (AnyReaderError, R1, R2, SerdeError, TypesysError, OSError, EOFError, ValueError,
            KeyError, IndexError, AssertionError, struct.error, sqlite3.Error)


@contextmanager
def open_log(path):
    """An open ``rosbags.highlevel.AnyReader`` of the log ``path``; RosLogError if it is not
    a readable log."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    p = Path(path)
    if not p.exists():
        raise RosLogError(f"ROS log {p} not found")
    kind = log_kind(p)
    if kind is None:
        raise RosLogError(f"{p} is not a ROS log: expected a .bag (ROS 1), a .mcap, a .db3 "
                          "or a ROS 2 bag directory (with metadata.yaml)")
    store = get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.ROS2_HUMBLE)
    errors = _parse_errors()
    try:
        reader = AnyReader([p], default_typestore=store)
        reader.open()
    except RlpfDockError:
        raise
    except errors as e:
        raise RosLogError(f"{p}: not a readable {kind} log (corrupt or truncated?): "
                          f"{str(e)[:200] or type(e).__name__}") from e
    try:
        yield reader
    finally:
        try:
            reader.close()
        except errors:  # noqa: S110 - closing a reader of a corrupt file
            pass


def topic_connections(reader, path, topic: str, types: tuple[str, ...], what: str):
    """The connections of ``topic``; RosLogError naming the topics of the log if it has none,
    or if the topic's type is not one of ``types``."""
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        have = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
        match = [t for t in have if any(ty in t for ty in types)]
        raise RosLogError.at(path, f"{what} topic", topic,
                             f"not in this log; {what} topics there: "
                             f"{', '.join(match) or 'none'} (all: {', '.join(have) or 'none'})")
    for c in conns:
        if c.msgtype not in types:
            raise RosLogError.at(path, f"{what} topic", topic,
                                 f"is {c.msgtype}, expected {' or '.join(types)}")
    return conns


def stamp_ns(header) -> int:
    """A header's stamp in integer ns."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def scan_from_msg(msg, where: str) -> LaserScan:
    """A LaserScan of a sensor_msgs/LaserScan message (a negative angle increment is turned
    into the same beams in counter-clockwise order); InvalidScanError naming ``where``."""
    ranges = np.asarray(msg.ranges, dtype=float)
    inten = np.asarray(msg.intensities, dtype=float) if len(msg.intensities) else None
    a0, inc, dt = float(msg.angle_min), float(msg.angle_increment), float(msg.time_increment)
    if inc < 0 and len(ranges):
        a0, inc, dt = a0 + (len(ranges) - 1) * inc, -inc, -dt
        ranges = ranges[::-1]
        inten = None if inten is None else inten[::-1]
    ns = stamp_ns(msg.header)
    try:
        return LaserScan(a0, inc, float(msg.range_min), float(msg.range_max), ranges, inten,
                         ns * 1e-9, str(msg.header.frame_id), abs(dt), float(msg.scan_time),
                         {"stamp_ns": ns})
    except InvalidScanError as e:
        raise InvalidScanError.at(where, e.field, e.value, e.rule) from e


def header(store, ns: int, frame_id: str):
    t = store.types["builtin_interfaces/msg/Time"](sec=int(ns // 1_000_000_000),
                                                   nanosec=int(ns % 1_000_000_000))
    H = store.types["std_msgs/msg/Header"]
    if "seq" in H.__dataclass_fields__:  # ROS 1
        return H(seq=0, stamp=t, frame_id=frame_id)
    return H(stamp=t, frame_id=frame_id)


def scan_ns(scan: LaserScan) -> int:
    """The stamp of a scan in ns: the log's exact one when it came from a log."""
    ns = scan.meta.get("stamp_ns") if isinstance(scan.meta, dict) else None
    return int(ns) if isinstance(ns, int) else int(round(scan.stamp * 1e9))


def scan_to_msg(scan: LaserScan, store):
    """The sensor_msgs/LaserScan message of a scan (ranges as float32, no return = +inf)."""
    inten = (np.zeros(0, np.float32) if scan.intensities is None
             else scan.intensities.astype(np.float32))
    return store.types[SCAN_TYPE](
        header=header(store, scan_ns(scan), scan.frame_id), angle_min=scan.angle_min,
        angle_max=scan.angle_max, angle_increment=scan.angle_increment,
        time_increment=scan.time_increment, scan_time=scan.scan_time,
        range_min=scan.range_min, range_max=scan.range_max,
        ranges=scan.ranges.astype(np.float32), intensities=inten)


def image_from_msg(msg, msgtype: str, where: str) -> np.ndarray:
    """RGB uint8 (H, W, 3) of an Image or CompressedImage message; InvalidImageError naming
    ``where`` (unsupported encoding, size, short data, undecodable)."""
    from rlpf.image_io import MAX_IMAGE_PIXELS

    data = np.asarray(msg.data, dtype=np.uint8)
    if msgtype == COMPRESSED_TYPE:
        import cv2

        from rlpf.image_io import image_header

        _, w, h = image_header(data.tobytes(), where)
        img = cv2.imdecode(data, cv2.IMREAD_COLOR)
        if img is None or img.shape[:2] != (h, w):
            raise InvalidImageError(f"{where}: compressed image not decodable")
        return np.ascontiguousarray(img[:, :, ::-1])
    enc = str(msg.encoding).lower()
    if enc not in ENCODINGS:
        raise InvalidImageError(f"{where}: image encoding {msg.encoding!r} not supported "
                                f"(supported: {', '.join(ENCODINGS)})")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    ch, order = ENCODINGS[enc]
    if h < 1 or w < 1 or h * w > MAX_IMAGE_PIXELS:
        raise InvalidImageError(f"{where}: image of {w}x{h} px (1 to "
                                f"{MAX_IMAGE_PIXELS / 1e6:g} Mpx)")
    if step < w * ch or data.size < step * h:
        raise InvalidImageError(f"{where}: image data of {data.size} bytes, step {step}, "
                                f"too short for {w}x{h} {enc}")
    rows = data[:step * h].reshape(h, step)[:, :w * ch].reshape(h, w, ch)
    return np.ascontiguousarray(rows[:, :, list(order)])


def image_to_msg(image: np.ndarray, store, ns: int, frame_id: str = "camera"):
    """A sensor_msgs/Image (rgb8) of an RGB uint8 image."""
    h, w = image.shape[:2]
    return store.types[IMAGE_TYPE](header=header(store, ns, frame_id), height=h, width=w,
                                   encoding="rgb8", is_bigendian=0, step=3 * w,
                                   data=np.ascontiguousarray(image, np.uint8).ravel())


@dataclass
class StampedImage:
    """A camera image of a log: its stamp, frame and pixels (None with ``error`` if its
    message could not be decoded)."""

    stamp_ns: int
    frame_id: str
    image: np.ndarray | None
    error: str = ""


def scans_with_images(path, scan_topic: str, image_topic: str | None = None,
                      max_dt: float = 0.05) -> Iterator[tuple[LaserScan, StampedImage | None]]:
    """Each scan of ``scan_topic`` in log order with the image of ``image_topic`` nearest to
    it in header stamp, within ``max_dt`` s (None: no image near enough, or no image topic)."""
    p = Path(path)
    with open_log(p) as reader:
        scans = topic_connections(reader, p, scan_topic, (SCAN_TYPE,), "scan")
        images = (topic_connections(reader, p, image_topic, (IMAGE_TYPE, COMPRESSED_TYPE),
                                    "image") if image_topic else [])
        img_ids = {c.id for c in images}
        win = int(round(max_dt * 1e9))
        pending: deque[LaserScan] = deque()
        buf: deque[tuple[int, object, int]] = deque()  # (stamp ns, connection, raw), recent
        n_scan = n_img = 0
        newest = None
        for conn, raw in _messages(reader, p, scans + images):
            if conn.id in img_ids:
                n_img += 1
                ns = _image_stamp(reader, conn, raw, p, n_img)
                buf.append((ns, conn, raw))
                newest = ns if newest is None else max(newest, ns)
            else:
                n_scan += 1
                where = f"{p} {scan_topic} message {n_scan}"
                msg = _deserialize(reader, raw, conn, where)
                pending.append(scan_from_msg(msg, where))
            while pending and (not images or (newest is not None
                                              and newest > scan_ns(pending[0]) + win)):
                s = pending.popleft()
                yield s, _pair(reader, s, buf, win, p, image_topic)
            floor = scan_ns(pending[0]) if pending else None
            while len(buf) > 1 and floor is not None and buf[0][0] < floor - win:
                buf.popleft()
            while len(buf) > 256:  # a log whose images never reach the scans' stamps
                buf.popleft()
        while pending:
            s = pending.popleft()
            yield s, _pair(reader, s, buf, win, p, image_topic)


def _messages(reader, path: Path, conns):
    errors = _parse_errors()
    it = reader.messages(connections=conns)
    while True:
        try:
            conn, _t, raw = next(it)
        except StopIteration:
            return
        except errors as e:
            raise RosLogError(f"{path}: corrupt or truncated log while reading messages: "
                              f"{str(e)[:200] or type(e).__name__}") from e
        yield conn, raw


def _deserialize(reader, raw, conn, where: str):
    try:
        return reader.deserialize(raw, conn.msgtype)
    except _parse_errors() as e:
        raise RosLogError(f"{where}: not a valid {conn.msgtype} message: "
                          f"{str(e)[:160] or type(e).__name__}") from e


def _image_stamp(reader, conn, raw, path: Path, k: int) -> int:
    return stamp_ns(_deserialize(reader, raw, conn, f"{path} {conn.topic} message {k}").header)


def _pair(reader, scan: LaserScan, buf, win: int, path: Path, topic) -> StampedImage | None:
    if not buf:
        return None
    ns = scan_ns(scan)
    st, conn, raw = min(buf, key=lambda b: abs(b[0] - ns))
    if abs(st - ns) > win:
        return None
    where = f"{path} {topic} image at stamp {st} ns"
    msg = _deserialize(reader, raw, conn, where)
    try:
        return StampedImage(st, str(msg.header.frame_id),
                            image_from_msg(msg, conn.msgtype, where))
    except InvalidImageError as e:
        return StampedImage(st, str(msg.header.frame_id), None, str(e))


# ------------------------------------------------------------------------- writing --------
SETPOINTS_TYPE = "rlpf_dock_msgs/msg/Setpoints"
SETPOINTS_MSG = """std_msgs/Header header
float64 steer_angle      # rad, delta > 0: rear wheel turned left
float64 steer_rate       # rad/s
float64 speed            # m/s of the rear-wheel centre, < 0 reverse
uint32 plan_id           # 0: no plan yet
uint8 phase              # index in phase_names
string phase_name
"""


def typestore(ros1: bool):
    """A rosbags typestore (ROS 1 Noetic or ROS 2 Humble) with rlpf_dock_msgs/Setpoints."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(SETPOINTS_MSG, SETPOINTS_TYPE))
    return store


def output_kind(path) -> str:
    """'ros1' (.bag), 'mcap' (.mcap file) or 'ros2' (bag directory, sqlite3)."""
    p = Path(path)
    if p.suffix == ".bag":
        return "ros1"
    if p.suffix == ".mcap":
        return "mcap"
    if p.suffix == ".db3":
        raise OutputError(f"{p}: write a ROS 2 bag as a directory name (no .db3), a .mcap "
                          "or a .bag")
    return "ros2"


class LogWriter:
    """A ROS log being written (a context manager): ``add(topic, msgtype)`` then
    ``write(conn, t_ns, msg)`` / ``write_raw``; renamed into place on a clean exit."""

    def __init__(self, path, force: bool = False):
        self.path = Path(path)
        self.kind = output_kind(self.path)
        self.ros1 = self.kind == "ros1"
        if self.path.is_dir() and not (self.path / "metadata.yaml").is_file():
            raise OutputError(f"{self.path} is a directory that is not a ROS 2 bag; "
                              "refusing to replace it")
        if not self.path.is_dir():
            refuse_overwrite(self.path, force)
        elif not force:
            raise OutputExistsError(f"{self.path} exists; refusing to overwrite it (use "
                                    "--force)")
        self.store = typestore(self.ros1)
        self._tmp: Path | None = None
        self._writer = None
        self._conns: dict[str, object] = {}

    def __enter__(self) -> LogWriter:
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        parent = self.path.parent if str(self.path.parent) else Path(".")
        try:
            self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", dir=parent))
        except OSError as e:
            raise OutputError(f"cannot write {self.path}: {e.strerror or e}") from e
        inner = self._tmp / self.path.name
        if self.ros1:
            self._writer = Writer1(inner)
        else:
            plugin = StoragePlugin.MCAP if self.kind == "mcap" else StoragePlugin.SQLITE3
            self._writer = Writer2(inner, version=Writer2.VERSION_LATEST,
                                   storage_plugin=plugin)
        self._writer.open()
        return self

    def add(self, topic: str, msgtype: str, store=None):
        """The connection of ``topic`` (added once)."""
        if topic not in self._conns:
            self._conns[topic] = self._writer.add_connection(topic, msgtype,
                                                             typestore=store or self.store)
        return self._conns[topic]

    def write(self, topic: str, msgtype: str, t_ns: int, msg) -> None:
        conn = self.add(topic, msgtype)
        raw = (self.store.serialize_ros1(msg, msgtype) if self.ros1
               else self.store.serialize_cdr(msg, msgtype))
        self._writer.write(conn, int(t_ns), raw)

    def write_raw(self, conn, t_ns: int, raw) -> None:
        self._writer.write(conn, int(t_ns), raw)

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            self._writer.close()
            if exc_type is None:
                self._publish()
        finally:
            if self._tmp is not None:
                shutil.rmtree(self._tmp, ignore_errors=True)

    def _publish(self) -> None:
        inner = self._tmp / self.path.name
        src = inner
        if self.kind == "mcap":  # the storage file of the bag directory, alone
            files = sorted(inner.glob("*.mcap"))
            src = files[0]
        try:
            if self.path.is_dir():  # a ROS 2 bag replaced with --force
                old = self._tmp / ".old"
                self.path.rename(old)
            src.rename(self.path)
        except OSError as e:
            raise OutputError(f"cannot write {self.path}: {e.strerror or e}") from e


def pose_msg(store, ns: int, frame_id: str, x: float, y: float, yaw: float, cov3,
             z: float = 0.0):
    """geometry_msgs/PoseWithCovarianceStamped of a planar pose (m, rad) with its 3x3
    covariance of (x, y, yaw) placed at (x, y, rot z) of the 6x6 row-major covariance;
    z, roll, pitch are fixed by the planar model (variance 0)."""
    T = store.types
    c6 = np.zeros((6, 6))
    idx = [0, 1, 5]
    c = np.asarray(cov3, dtype=float).reshape(3, 3)
    c6[np.ix_(idx, idx)] = np.where(np.isfinite(c), c, 0.0)
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=float(np.sin(yaw / 2)),
                                          w=float(np.cos(yaw / 2)))
    pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](
        x=float(x), y=float(y), z=float(z)), orientation=q)
    return T[POSE_TYPE](header=header(store, ns, frame_id),
                        pose=T["geometry_msgs/msg/PoseWithCovariance"](
                            pose=pose, covariance=c6.ravel()))


def read_poses(path, topic: str) -> list[dict]:
    """The PoseWithCovarianceStamped messages of ``topic``: stamp_ns, frame_id, x, y, yaw,
    covariance (3x3 of x, y, yaw)."""
    p = Path(path)
    out = []
    with open_log(p) as reader:
        conns = topic_connections(reader, p, topic, (POSE_TYPE,), "pose")
        for k, (conn, raw) in enumerate(_messages(reader, p, conns), 1):
            m = _deserialize(reader, raw, conn, f"{p} {topic} message {k}")
            q = m.pose.pose.orientation
            c = np.asarray(m.pose.covariance, dtype=float).reshape(6, 6)[np.ix_([0, 1, 5],
                                                                                [0, 1, 5])]
            out.append({"stamp_ns": stamp_ns(m.header), "frame_id": m.header.frame_id,
                        "x": m.pose.pose.position.x, "y": m.pose.pose.position.y,
                        "yaw": float(2 * np.arctan2(q.z, q.w)), "covariance": c})
    return out


def copy_log(reader, writer: LogWriter, path: Path, skip: tuple[str, ...] = ()) -> int:
    """Copy every message of an open input log into ``writer`` (same ROS version) but those
    of the ``skip`` topics (replaced by the caller); the number of messages copied."""
    if reader.is2 == writer.ros1:
        raise RosLogError(f"{path} is a ROS {'2' if reader.is2 else '1'} log: its topics can "
                          f"be copied only into a ROS {'2' if reader.is2 else '1'} output "
                          f"({'.mcap or a bag directory' if reader.is2 else '.bag'}); or "
                          "write the detections as .jsonl")
    conns = {}
    for c in reader.connections:
        if c.topic not in conns and c.topic not in skip:
            conns[c.topic] = writer.add(c.topic, c.msgtype, reader.typestore)
    n = 0
    if not conns:  # (no connections would read every topic)
        return n
    errors = _parse_errors()
    it = reader.messages(connections=[c for c in reader.connections if c.topic in conns])
    while True:
        try:
            conn, t, raw = next(it)
        except StopIteration:
            return n
        except errors as e:
            raise RosLogError(f"{path}: corrupt or truncated log while copying: "
                              f"{str(e)[:200] or type(e).__name__}") from e
        writer.write_raw(conns[conn.topic], t, raw)
        n += 1
