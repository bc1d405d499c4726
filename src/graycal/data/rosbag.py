"""ROS1 (``.bag``) and ROS2 (folder with ``metadata.yaml``, sqlite3 or mcap) bags, through
``rosbags`` (no ROS needed): reader into a :class:`Recording`, and a writer used by the
simulator and the tests.

- Messages: ``sensor_msgs/Image`` (mono8, mono16, bgr8, rgb8, bgra8, rgba8, bayer_*) and
  ``sensor_msgs/CompressedImage`` become grey frames; ``sensor_msgs/Imu`` gives
  ``angular_velocity`` [rad/s] and ``linear_acceleration`` [m/s^2].
- Times are the messages' ``header.stamp`` (the sensor's time, not the recording time), which
  must increase strictly per topic.
- Topics: ``camera_topics`` / ``imu_topic`` name them; without names every image topic is a
  camera (``cam0``, ``cam1``, ... in topic order) and the IMU topic must be the only one.
- Images are decoded lazily, when a detector reads them; the target comes from a Kalibr target
  file (``target_file``, or ``target.yaml`` beside the bag).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from graycal.data.csv_table import check_imu_values
from graycal.data.images import ImageSource, to_gray8
from graycal.data.recording import CameraStream, ImuSamples, Recording, seconds_since
from graycal.data.target_yaml import read_target_yaml
from graycal.errors import DatasetError

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
IMU_TYPE = "sensor_msgs/msg/Imu"


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _decode(msg, msgtype: str, where: str) -> np.ndarray:
    if msgtype.endswith("CompressedImage"):
        return to_gray8(cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED), where)
    enc, h, w = msg.encoding.lower(), int(msg.height), int(msg.width)
    data = np.frombuffer(bytes(msg.data), np.uint8)
    try:
        if enc in ("mono8", "8uc1"):
            return data.reshape(h, int(msg.step))[:, :w].copy()
        if enc in ("mono16", "16uc1"):
            img = data.view(">u2" if msg.is_bigendian else "<u2").reshape(h, int(msg.step) // 2)[:, :w]
            return to_gray8(img.astype(np.uint16), where)
        if enc in ("bgr8", "rgb8", "bgra8", "rgba8"):
            ch = 4 if enc.endswith("a8") else 3
            img = data.reshape(h, int(msg.step))[:, : w * ch].reshape(h, w, ch)
            code = {
                "bgr8": cv2.COLOR_BGR2GRAY,
                "rgb8": cv2.COLOR_RGB2GRAY,
                "bgra8": cv2.COLOR_BGRA2GRAY,
                "rgba8": cv2.COLOR_RGBA2GRAY,
            }[enc]
            return cv2.cvtColor(img, code)
        if enc.startswith("bayer_") and enc.endswith("8"):
            code = {
                "rggb": cv2.COLOR_BayerBG2GRAY,
                "bggr": cv2.COLOR_BayerRG2GRAY,
                "gbrg": cv2.COLOR_BayerGR2GRAY,
                "grbg": cv2.COLOR_BayerGB2GRAY,
            }[enc[6:10]]
            return cv2.cvtColor(data.reshape(h, int(msg.step))[:, :w].copy(), code)
    except (ValueError, KeyError):
        raise DatasetError(where, f"image data does not match its encoding {msg.encoding!r} ({w}x{h})") from None
    raise DatasetError(where, f"unsupported image encoding {msg.encoding!r}")


def _open(path: Path):
    from rosbags.highlevel import AnyReader

    try:
        reader = AnyReader([path], default_typestore=_typestore())
        reader.open()
    except Exception as e:  # rosbags raises its own reader errors for damaged bags
        raise DatasetError(
            path,
            f"cannot read the bag ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else 'truncated or damaged'})",
        ) from None
    return reader


class BagImages(ImageSource):
    """The frames of one image topic, decoded when read; sequential reads stream the bag once."""

    def __init__(self, path: Path, topic: str, stamps_ns: np.ndarray):
        self.path, self.topic, self.stamps_ns = Path(path), topic, np.asarray(stamps_ns, np.int64)
        self._reader = self._it = None
        self._next = 0

    def __len__(self) -> int:
        return int(self.stamps_ns.size)

    def __getstate__(self):
        return {"path": self.path, "topic": self.topic, "stamps_ns": self.stamps_ns}

    def __setstate__(self, d):
        self.__init__(d["path"], d["topic"], d["stamps_ns"])

    def _restart(self, k: int) -> None:
        if self._reader is None:
            self._reader = _open(self.path)
        conns = [c for c in self._reader.connections if c.topic == self.topic]
        self._it = self._reader.messages(connections=conns)
        self._next = 0
        while self._next < k:
            next(self._it)
            self._next += 1

    def read(self, k: int) -> np.ndarray:
        if self._it is None or k != self._next:
            self._restart(k)
        try:
            conn, _, raw = next(self._it)
        except StopIteration:
            raise DatasetError(self.path, f"{self.topic}: frame {k} missing (bag changed while reading?)") from None
        except Exception as e:
            raise DatasetError(
                self.path, f"cannot read frame {k} of {self.topic} ({type(e).__name__}); truncated bag?"
            ) from None
        self._next += 1
        return _decode(self._reader.deserialize(raw, conn.msgtype), conn.msgtype, f"{self.path}:{self.topic}[{k}]")

    def name(self, k: int) -> str:
        return f"{self.path}:{self.topic}@{self.stamps_ns[k]}"

    def fingerprint(self) -> str:
        import hashlib

        st = self.path.stat() if self.path.is_file() else next(iter(sorted(self.path.glob("*"))), self.path).stat()
        return hashlib.sha1(
            f"{self.path.name}:{self.topic}:{st.st_size}:{st.st_mtime_ns}:{self.stamps_ns.size}".encode()
        ).hexdigest()


def is_rosbag(path: Path) -> bool:
    p = Path(path)
    return (p.is_file() and p.suffix in (".bag", ".mcap", ".db3")) or (p.is_dir() and (p / "metadata.yaml").exists())


def read_rosbag(
    path: str | Path,
    target_file: str | Path | None = None,
    camera_topics: list[str] | None = None,
    imu_topic: str | None = None,
) -> Recording:
    path = Path(path)
    if not path.exists():
        raise DatasetError(path, "bag not found")
    reader = _open(path)
    try:
        by_topic = {}
        for c in reader.connections:
            by_topic.setdefault(c.topic, c.msgtype)
        listing = ", ".join(f"{t} ({m})" for t, m in sorted(by_topic.items())) or "none"
        imu_topics = sorted(t for t, m in by_topic.items() if m == IMU_TYPE)
        if imu_topic is None:
            if len(imu_topics) != 1:
                raise DatasetError(
                    path,
                    f"{'no' if not imu_topics else 'several'} sensor_msgs/Imu topics ({', '.join(imu_topics) or listing}): choose one with --imu-topic",
                )
            imu_topic = imu_topics[0]
        elif by_topic.get(imu_topic) != IMU_TYPE:
            raise DatasetError(path, f"no sensor_msgs/Imu topic {imu_topic!r} (topics: {listing})")
        cams = camera_topics or sorted(t for t, m in by_topic.items() if m in IMAGE_TYPES)
        if not cams:
            raise DatasetError(path, f"no image topics (topics: {listing})")
        for t in cams:
            if by_topic.get(t) not in IMAGE_TYPES:
                raise DatasetError(path, f"no image topic {t!r} (topics: {listing})")
        stamps: dict[str, list[int]] = {t: [] for t in [imu_topic, *cams]}
        imu_vals = []
        wanted = [c for c in reader.connections if c.topic in stamps]
        try:
            for conn, _, raw in reader.messages(connections=wanted):
                msg = reader.deserialize(raw, conn.msgtype)  # images: only the stamp is kept, pixels are decoded lazily
                stamps[conn.topic].append(int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec))
                if conn.msgtype == IMU_TYPE:
                    w, a = msg.angular_velocity, msg.linear_acceleration
                    imu_vals.append((w.x, w.y, w.z, a.x, a.y, a.z))
        except Exception as e:
            raise DatasetError(path, f"cannot read the bag's messages ({type(e).__name__}); truncated bag?") from None
    finally:
        reader.close()
    for t, s in stamps.items():
        d = np.diff(np.asarray(s, np.int64))
        if d.size and np.any(d <= 0):
            i = int(np.flatnonzero(d <= 0)[0])
            raise DatasetError(
                path, f"{t}: header stamps not strictly increasing at message {i + 1} ({s[i]} then {s[i + 1]})"
            )
    t_imu = np.asarray(stamps[imu_topic], np.int64)
    if t_imu.size < 2:
        raise DatasetError(path, f"{imu_topic}: needs at least 2 IMU messages, has {t_imu.size}")
    vals = np.asarray(imu_vals, float)
    if not np.all(np.isfinite(vals)):
        raise DatasetError(path, f"{imu_topic}: NaN or infinite IMU values")
    check_imu_values(f"{path} ({imu_topic})", t_imu, vals[:, :3], vals[:, 3:])
    t0 = int(t_imu[0])
    imu = ImuSamples(seconds_since(t_imu, t0), vals[:, :3], vals[:, 3:])
    cameras = {}
    for i, t in enumerate(cams):
        ts = np.asarray(stamps[t], np.int64)
        if ts.size == 0:
            raise DatasetError(path, f"{t}: no messages")
        if ts[-1] < t_imu[0] or ts[0] > t_imu[-1]:
            raise DatasetError(path, f"{t}: frame times do not overlap the IMU's time range")
        cameras[f"cam{i}"] = CameraStream(f"cam{i}", seconds_since(ts, t0), BagImages(path, t, ts))
    tfile = Path(target_file) if target_file is not None else path.parent / "target.yaml"
    target = read_target_yaml(tfile) if (target_file is not None or tfile.exists()) else None
    return Recording(t0, imu, cameras, target, str(path))


def write_rosbag(
    rec: Recording,
    path: str | Path,
    ros_version: int = 1,
    camera_topic: str = "/{cam}/image_raw",
    imu_topic: str = "/imu0",
    compressed: bool = False,
) -> Path:
    """Write ``rec``'s IMU and images (``mono8`` Image messages, or PNG CompressedImage
    messages with ``compressed``) as a ROS1 or ROS2 bag."""
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if ros_version == 1:
        from rosbags.rosbag1 import Writer

        ts = get_typestore(Stores.ROS1_NOETIC)
        writer, serialize = Writer(path), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import Writer

        ts = get_typestore(Stores.ROS2_HUMBLE)
        writer, serialize = Writer(path, version=8), ts.serialize_cdr
    T = ts.types

    def header(ns: int, frame: str):
        stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        extra = {"seq": 0} if ros_version == 1 else {}
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame, **extra)

    Vec, Quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    msgs = []
    for ns, w, a in zip(rec.to_ns(rec.imu.t_s), rec.imu.gyro_rad_s, rec.imu.accel_m_s2):
        m = T["sensor_msgs/msg/Imu"](
            header=header(int(ns), "imu"),
            orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.full(9, -1.0),
            angular_velocity=Vec(x=float(w[0]), y=float(w[1]), z=float(w[2])),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=Vec(x=float(a[0]), y=float(a[1]), z=float(a[2])),
            linear_acceleration_covariance=np.zeros(9),
        )
        msgs.append((int(ns), imu_topic, "sensor_msgs/msg/Imu", m))
    for name, cam in rec.cameras.items():
        if cam.images is None:
            raise DatasetError(path, f"{name} has no images to write")
        for k, ns in enumerate(rec.to_ns(cam.t_s)):
            img = cam.images.read(k)
            if compressed:
                png = np.frombuffer(cv2.imencode(".png", img)[1].tobytes(), np.uint8)
                m = T["sensor_msgs/msg/CompressedImage"](header=header(int(ns), name), format="png", data=png)
                msgs.append((int(ns), camera_topic.format(cam=name), "sensor_msgs/msg/CompressedImage", m))
                continue
            m = T["sensor_msgs/msg/Image"](
                header=header(int(ns), name),
                height=img.shape[0],
                width=img.shape[1],
                encoding="mono8",
                is_bigendian=0,
                step=img.shape[1],
                data=img.reshape(-1),
            )
            msgs.append((int(ns), camera_topic.format(cam=name), "sensor_msgs/msg/Image", m))
    msgs.sort(key=lambda x: x[0])
    with writer:
        conns = {}
        for ns, topic, msgtype, m in msgs:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(conns[topic], ns, serialize(m, msgtype))
    return path
