"""Write and read rosbag2 bags of the R2R stack with the pure-Python ``rosbags``.

This module does not import rclpy: the in-process simulation writes bags with
it and the analysis tools read them, neither needs a ROS installation.  The
bags are ordinary rosbag2 bags (metadata version 9, as written by ROS 2 Jazzy)
that ``ros2 bag info/play`` understands, and bags recorded with
``ros2 bag record`` can be read here.  Tested with ``rosbags==0.11.9``.

Message conventions (all topics ``sensor_msgs/msg/JointState`` stamped with the
sample time in ``header.stamp``, the run id ``loop.run_id`` in ``header.frame_id``):

``/r2r/measurement``
    name = ``["unwinder", "rewinder", "web"]``;
    position = [theta_u rad, theta_r rad, web length fed m];
    velocity = [omega_u rad/s, omega_r rad/s, line speed m/s];
    effort = [torque_u N m, torque_r N m (applied over the interval ending at
    the stamp), tension N].
``/r2r/command``
    name = ``["unwinder", "rewinder"]``; effort = [M_u, M_r] N m;
    position/velocity empty.
labeled vector topics (``/r2r/disturbance_estimate``, ``/r2r/truth``,
``/r2r/controller/internals``, ...)
    name = signal labels, effort = the values, position/velocity empty.
``/clock``
    ``rosgraph_msgs/msg/Clock``.
``/r2r/run_parameters``
    ``std_msgs/msg/String`` with the run's flat parameter set as YAML, written
    once at the start with a latched QoS (reliable + transient_local).  The
    same YAML is also stored in the bag metadata ``custom_data`` under
    ``r2r.run_parameters``.

Storage notes (measured with rosbags 0.11.9, see ``test/test_bagio.py``)
-----------------------------------------------------------------------
* MCAP is written with ``rosbags.rosbag2.Writer(path, version=9,
  storage_plugin=StoragePlugin.MCAP)``.  Messages are collected in an
  in-memory chunk that is written to the file once it holds more than 1 MiB
  (hard-coded ``2**20`` in ``McapWriter.write``, no option).  The summary, the
  footer and ``metadata.yaml`` are written only by ``close()``.  A writer
  killed with SIGKILL leaves an ``.mcap`` without footer that rosbags refuses
  to open ("File end magic is invalid"), and no ``metadata.yaml``.
  :class:`BagWriter` therefore closes the pending chunk every
  ``flush_interval_s`` seconds of wall time (default 1 s), and
  :func:`recover_bag` rebuilds a readable bag from every complete chunk.
  The loss after a SIGKILL is the pending chunk: at most ``flush_interval_s``
  of wall time and at most 1 MiB of messages (about 5000 JointState messages).
* sqlite3 is written by rosbags inside a single transaction that is committed
  only by ``close()``: a SIGKILL loses everything.  :class:`BagWriter`
  commits every ``flush_interval_s`` and every 1 MiB of messages, which bounds
  the loss the same way; :func:`recover_bag` rolls the killed transaction
  back and writes the missing ``metadata.yaml``.
* Fast DDS' ``rclpy.serialization.serialize_message`` returns its *estimated*
  size, not the used one: when a float64 sequence of a JointState is empty
  the buffer usually ends with 4 to 12 bytes of garbage (uninitialized
  memory); the exact count depends on the alignment of the name strings.
  With rmw_fastrtps_cpp this happens for ``/r2r/command`` and every labeled
  vector topic of the stack (empty position/velocity: 8 extra bytes), not for
  ``/r2r/measurement``.  rosbags' ``Typestore.deserialize_cdr`` tolerates at
  most 3 trailing bytes and raises ``SerdeError('CDR message size mismatch')``
  on those buffers.  :meth:`BagWriter.write_raw` therefore parses every message, refuses
  bytes that do not decode as the topic's type, and stores the message without
  the trailing bytes (which ROS 2 never reads); :func:`read_bag` decodes
  tolerantly, so bags recorded elsewhere with such bytes are read as well.
  Messages received through a DDS subscription (``raw=True``) carried no such
  bytes in a test with rmw_fastrtps_cpp, and messages serialized by rosbags
  never do.
* Reading a 600 000-message ``/r2r/measurement`` topic takes 2-3 s from
  MCAP (about 1.2 s of it is rosbags' own message iteration) and 1-2 s from
  sqlite3; writing it 3-5 s.  A whole 10-minute 1 kHz run (6 topics, 3.6 M
  messages, 683 MiB MCAP) reads in about 20 s.  In an MCAP bag every chunk
  holds every topic, so reading one topic costs nearly as much as reading all
  of them: ask for all needed topics in one :func:`read_bag` call.
  Sizes per 1000 messages (MCAP): measurement 198 KiB (56 KiB with
  ``compress=True``), command 128 KiB, 5-label vector 175 KiB, clock 58 KiB.
"""

from __future__ import annotations

import errno
import os
import shutil
import sqlite3
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Iterable, Iterator, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import yaml
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import (
    CompressionFormat,
    CompressionMode,
    Reader,
    StoragePlugin,
    Writer,
    WriterError,
)
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore

from . import topics as _topics
from .cdr import CDR_LE as _CDR_LE
from .cdr import JointStateCodec as _JointStateCodec
from .cdr import Malformed as _Malformed
from .cdr import align as _align
from .cdr import joint_state_layout as _joint_state_layout

PathLike = Union[str, "os.PathLike[str]"]

__all__ = [
    "STORAGE_DEFAULT",
    "STORAGES",
    "QOS_CONTROL",
    "QOS_LATCHED",
    "JOINT_STATE",
    "CLOCK",
    "STRING",
    "TOPIC_MEASUREMENT",
    "TOPIC_COMMAND",
    "TOPIC_DISTURBANCE_ESTIMATE",
    "TOPIC_TRUTH",
    "TOPIC_CONTROLLER_INTERNALS",
    "TOPIC_CLOCK",
    "TOPIC_RUN_PARAMETERS",
    "TOPIC_STATUS",
    "TOPIC_PARAMETER_EVENTS",
    "MEASUREMENT_NAMES",
    "COMMAND_NAMES",
    "EXPECTED_TYPES",
    "BagError",
    "BagWriter",
    "TopicData",
    "read_bag",
    "read_run_parameters",
    "bag_summary",
    "recover_bag",
]

# --------------------------------------------------------------------------------------
# Conventions
# --------------------------------------------------------------------------------------
STORAGE_DEFAULT = "mcap"
"""Default storage plugin (the default of ``ros2 bag record`` on Jazzy)."""

STORAGES = ("mcap", "sqlite3")

# Topic names and types: their one home is r2r_control.topics (no rclpy there either);
# the names below are this module's public aliases of them.
JOINT_STATE = _topics.JOINT_STATE
CLOCK = _topics.CLOCK_TYPE
STRING = _topics.STRING
PARAMETER_EVENT = _topics.PARAMETER_EVENT_TYPE

TOPIC_MEASUREMENT = _topics.MEASUREMENT
TOPIC_COMMAND = _topics.COMMAND
TOPIC_DISTURBANCE_ESTIMATE = _topics.ESTIMATE
TOPIC_TRUTH = _topics.TRUTH
TOPIC_CONTROLLER_INTERNALS = _topics.INTERNALS
TOPIC_CLOCK = _topics.CLOCK
TOPIC_RUN_PARAMETERS = _topics.RUN_PARAMETERS
TOPIC_STATUS = _topics.STATUS
TOPIC_PARAMETER_EVENTS = _topics.PARAMETER_EVENTS

MEASUREMENT_NAMES = _topics.MEASUREMENT_NAMES
COMMAND_NAMES = _topics.COMMAND_NAMES

EXPECTED_TYPES: Dict[str, str] = {**_topics.RECORDED_TOPICS,
                                  _topics.RUN_PARAMETERS: _topics.STRING}
"""Message type of every topic of the stack (``r2r_control.topics.RECORDED_TOPICS`` and
the latched run parameters).  A bag with another type on one of these topics is refused
by :func:`read_bag`."""

_READABLE_TYPES = (JOINT_STATE, CLOCK)

CUSTOM_KEY_PARAMETERS = "r2r.run_parameters"
CUSTOM_KEY_DESCRIPTION = "r2r.description"
CUSTOM_KEY_RECOVERED = "r2r.recovered"
#: The recorder's completeness mark (see ``analysis.bag_completeness``): ``r2r.complete``
#: "true"/"false", ``r2r.incomplete_reason`` text, ``r2r.missing`` JSON object topic ->
#: missing samples, ``r2r.end_status`` JSON of the plant's final status (or "").
CUSTOM_KEY_COMPLETE = "r2r.complete"
CUSTOM_KEY_INCOMPLETE_REASON = "r2r.incomplete_reason"
CUSTOM_KEY_MISSING = "r2r.missing"
CUSTOM_KEY_END_STATUS = "r2r.end_status"

# RMW_DURATION_INFINITE (INT64_MAX ns) as rosbag2 writes it: {sec: 9223372036, nsec: 854775807}.
_INFINITE = QosTime(9223372036, 854775807)

QOS_CONTROL = Qos(
    QosHistory.KEEP_LAST,
    10000,
    QosReliability.RELIABLE,
    QosDurability.VOLATILE,
    _INFINITE,
    _INFINITE,
    QosLiveliness.AUTOMATIC,
    _INFINITE,
    False,
)
"""Offered QoS of the control topics: reliable, volatile, keep_last depth 10000 (the
publishers' deep history, ``ros.node_runtime.QOS_PUBLISH``).

In ``metadata.yaml`` (version 9, as Jazzy) it is written as a list of maps with
string enums (``history: keep_last``, ``reliability: reliable``,
``durability: volatile``, ``liveliness: automatic``) and infinite durations as
``{sec: 9223372036, nsec: 854775807}``.  A live ``ros2 bag record`` writes the
QoS discovered from DDS, which carries no history: ``history: unknown,
depth: 0``; rosbag2 playback ignores history and depth anyway."""

QOS_LATCHED = QOS_CONTROL._replace(depth=1, durability=QosDurability.TRANSIENT_LOCAL)
"""Offered QoS of ``/r2r/run_parameters``: reliable, transient_local, keep_last 1
(like ``/robot_description``), so that ``ros2 bag play`` republishes it latched."""

_STORAGE_PLUGINS = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
_STORAGE_SUFFIX = {"mcap": ".mcap", "sqlite3": ".db3"}
_BLOCK = 8192  # messages decoded per block before they are copied into numpy buffers
_SQLITE_FLUSH_BYTES = 2**20  # sqlite3: also commit after this many message bytes (like a 1 MiB MCAP chunk)

_TYPESTORE = None


def _typestore():
    """Return the shared Jazzy typestore (created on first use)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


class BagError(Exception):
    """A bag cannot be read or written as asked.

    Parameters
    ----------
    path : str or path-like
        The bag (directory or storage file).
    problem : str
        What is wrong, in words.

    Attributes
    ----------
    path : str
        The bag path.
    problem : str
        The problem without the path.
    """

    def __init__(self, path: PathLike, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"bag {self.path}: {problem}")


# --------------------------------------------------------------------------------------
# CDR layout of sensor_msgs/msg/JointState (little endian): r2r_control.cdr
# --------------------------------------------------------------------------------------
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_CLOCK_LE = struct.Struct("<4xiI")


def _split_stamp(stamp_ns: int, what: str = "stamp_ns") -> Tuple[int, int]:
    """Split integer nanoseconds into builtin_interfaces/Time (sec int32, nanosec)."""
    try:
        stamp_ns = int(stamp_ns)
    except (TypeError, ValueError):
        raise TypeError(f"{what} must be an integer number of nanoseconds, got {stamp_ns!r}") from None
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    if not -(2**31) <= sec < 2**31:
        raise ValueError(f"{what}={stamp_ns} does not fit builtin_interfaces/Time (int32 seconds)")
    return sec, nsec


def _serialize_joint_state_rosbags(
    sec: int, nsec: int, names, position, velocity, effort, frame_id: str = ""
) -> bytes:
    """Serialize a JointState with the rosbags typestore (the reference encoder)."""
    ts = _typestore()
    js = ts.types[JOINT_STATE]
    hdr = ts.types["std_msgs/msg/Header"]
    tim = ts.types["builtin_interfaces/msg/Time"]
    msg = js(
        header=hdr(stamp=tim(sec=sec, nanosec=nsec), frame_id=frame_id),
        name=list(names),
        position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64),
        effort=np.asarray(effort, dtype=np.float64),
    )
    return bytes(ts.serialize_cdr(msg, JOINT_STATE, little_endian=True))


def _deserialize_tolerant(raw: bytes, msgtype: str) -> Tuple[Any, int]:
    """Deserialize CDR with rosbags' generated code, ignoring trailing bytes.

    Returns
    -------
    message, end : object, int
        The rosbags message object and the offset after its last field.
    """
    if len(raw) < 4 or raw[0:2] not in (b"\x00\x00", b"\x00\x01"):
        raise ValueError("not a CDR buffer (bad encapsulation header)")
    ts = _typestore()
    msgdef = ts.get_msgdef(msgtype)
    func = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
    try:
        message, pos = func(memoryview(raw)[4:], 0, msgdef.cls, ts)
    except (struct.error, UnicodeDecodeError, ValueError, IndexError) as exc:
        raise ValueError(f"does not decode as {msgtype}: {exc}") from None
    if pos + 4 > len(raw):
        raise ValueError(f"does not decode as {msgtype}: buffer too short")
    return message, pos + 4


# --------------------------------------------------------------------------------------
# Run parameters
# --------------------------------------------------------------------------------------
def _normalize_parameters(params: Mapping[str, Any]) -> Dict[str, Any]:
    """Check a flat parameter dict and convert numpy values to plain Python."""
    if not isinstance(params, Mapping):
        raise TypeError(f"run_parameters must be a mapping, got {type(params).__name__}")

    def scalar(key: str, value: Any) -> Any:
        if isinstance(value, np.generic):
            value = value.item()
        if isinstance(value, (bool, int, float, str)):
            return value
        raise TypeError(
            f"run parameter {key!r}: {value!r} ({type(value).__name__}) is not a "
            "bool, int, float, str or a list of them"
        )

    out: Dict[str, Any] = {}
    for key, value in params.items():
        if not isinstance(key, str):
            raise TypeError(f"run parameter names must be strings, got {key!r}")
        if isinstance(value, (list, tuple, np.ndarray)):
            out[key] = [scalar(key, v) for v in (value.tolist() if isinstance(value, np.ndarray) else value)]
        else:
            out[key] = scalar(key, value)
    return out


def _dump_parameters(params: Mapping[str, Any]) -> str:
    return yaml.safe_dump(dict(params), sort_keys=False, default_flow_style=None, width=1000)


def _load_parameters(path: PathLike, text: str, where: str) -> Dict[str, Any]:
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise BagError(path, f"run parameters in {where} are not valid YAML: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise BagError(path, f"run parameters in {where} are not a YAML mapping")
    return data


# --------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------
class BagWriter:
    """Write a rosbag2 bag (MCAP or sqlite3) with the R2R message conventions.

    Parameters
    ----------
    path : str or path-like
        Bag directory to create.  It must not exist; the parent directories are
        created if needed.
    storage : {"mcap", "sqlite3"}
        Storage plugin, default :data:`STORAGE_DEFAULT` ("mcap").
    run_parameters : dict, optional
        The run's full flat parameter set (``{"web.thickness": 5e-05, ...}``,
        values bool, int, float, str or lists of them).  Written as YAML on the
        latched topic ``/r2r/run_parameters`` (one ``std_msgs/msg/String``,
        logged with the timestamp of the first message written, or 0) and into
        the metadata ``custom_data`` (key ``r2r.run_parameters``).
    description : str
        Free text stored in ``custom_data`` (key ``r2r.description``).
    flush_interval_s : float or None
        Wall-clock seconds between forced flushes (MCAP: the pending chunk is
        written; sqlite3: the transaction is committed), which bounds what a
        SIGKILL loses; sqlite3 also commits after every 1 MiB of messages
        (MCAP chunks are closed by rosbags at 1 MiB anyway).  ``None`` leaves
        it to rosbags (MCAP: 1 MiB chunks; sqlite3: nothing is committed
        before :meth:`close`, a SIGKILL loses everything).
    compress : bool
        MCAP only: zstd-compress every chunk (storage-level compression, read
        natively by ``ros2 bag``; ``metadata.yaml`` says no compression).
    custom_data : mapping of str to str, optional
        More metadata ``custom_data`` entries (e.g. the completeness mark
        ``r2r.complete``); :meth:`set_custom_data` adds or changes one until
        :meth:`close`.

    Raises
    ------
    FileExistsError
        If ``path`` exists (nothing is touched).
    ValueError
        For an unknown storage.
    TypeError
        For run parameters that are not flat scalars/lists.

    Notes
    -----
    Use it as a context manager.  Leaving the ``with`` block through an
    exception still finishes the bag, so the data written so far stays
    readable.  The writer is thread-safe.
    """

    def __init__(
        self,
        path: PathLike,
        *,
        storage: str = STORAGE_DEFAULT,
        run_parameters: Optional[Mapping[str, Any]] = None,
        description: str = "",
        flush_interval_s: Optional[float] = 1.0,
        compress: bool = False,
        custom_data: Optional[Mapping[str, str]] = None,
    ) -> None:
        path = Path(path)
        if storage not in _STORAGE_PLUGINS:
            raise ValueError(f"unknown storage {storage!r}; expected one of {STORAGES}")
        if compress and storage != "mcap":
            raise ValueError("compress=True needs the mcap storage (zstd chunk compression)")
        if os.path.lexists(path):
            raise FileExistsError(errno.EEXIST, "bag path exists already, not overwriting", str(path))
        params = None if run_parameters is None else _normalize_parameters(run_parameters)
        if flush_interval_s is not None and not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0 or None, got {flush_interval_s!r}")

        self.path = path
        self.storage = storage
        self.flush_interval_s = flush_interval_s
        self._lock = threading.RLock()
        self._closed = False
        self._writer = Writer(path, version=Writer.VERSION_LATEST, storage_plugin=_STORAGE_PLUGINS[storage])
        self._connections: Dict[str, Any] = {}
        self._codecs: Dict[Tuple[Any, ...], Optional[_JointStateCodec]] = {}
        self._raw_codecs: Dict[str, _JointStateCodec] = {}
        self._pending_parameters: Optional[bytes] = None
        self._count = 0
        self._unflushed = 0
        if params is not None:
            self._writer.set_custom_data(CUSTOM_KEY_PARAMETERS, _dump_parameters(params))
        if description:
            self._writer.set_custom_data(CUSTOM_KEY_DESCRIPTION, str(description))
        for key, value in (custom_data or {}).items():
            self.set_custom_data(key, value)
        if compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        try:
            self._writer.open()
        except WriterError as exc:  # created by someone else in between
            raise FileExistsError(errno.EEXIST, str(exc), str(path)) from None
        self._last_flush = time.monotonic()
        conn = getattr(self._writer.storage, "conn", None)
        if storage == "sqlite3" and conn is not None:
            # Commits without fsync (as rosbag2's default sqlite3 preset): what is
            # committed survives a killed process, not a power loss.
            conn.execute("PRAGMA synchronous=OFF")
        if params is not None:
            self.add_topic(TOPIC_RUN_PARAMETERS, STRING, latched=True)
            ts = _typestore()
            msg = ts.types[STRING](data=_dump_parameters(params))
            self._pending_parameters = bytes(ts.serialize_cdr(msg, STRING, little_endian=True))

    # -- context manager ---------------------------------------------------------------
    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        self.close()
        return False

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has been called."""
        return self._closed

    def set_custom_data(self, key: str, value: str) -> None:
        """Set one metadata ``custom_data`` entry (written by :meth:`close`).

        Raises
        ------
        TypeError
            If ``key`` or ``value`` is not a str.
        RuntimeError
            If the bag is closed already.
        """
        if not isinstance(key, str) or not isinstance(value, str):
            raise TypeError(f"custom_data needs str keys and values, got {key!r}: {value!r}")
        with self._lock:
            if self._closed:
                raise RuntimeError(f"bag {self.path} is closed: custom_data cannot change")
            self._writer.set_custom_data(key, value)

    @property
    def message_count(self) -> int:
        """Number of messages written so far."""
        return self._count

    @property
    def topics(self) -> Dict[str, str]:
        """Topics added so far, ``{topic: msgtype}``."""
        return {t: c.msgtype for t, c in self._connections.items()}

    # -- topics ------------------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, *, latched: bool = False) -> None:
        """Declare a topic.

        Parameters
        ----------
        topic : str
            Absolute topic name.
        msgtype : str
            Message type, e.g. ``"sensor_msgs/msg/JointState"``; it must be known
            to the rosbags Jazzy typestore.
        latched : bool
            Offer :data:`QOS_LATCHED` (reliable, transient_local, depth 1)
            instead of :data:`QOS_CONTROL`.

        Raises
        ------
        ValueError
            If the topic exists with another type or QoS, if the type is not one
            the stack uses on this topic (see :data:`EXPECTED_TYPES`) or unknown.
        """
        with self._lock:
            self._check_open()
            qos = QOS_LATCHED if latched else QOS_CONTROL
            if not topic.startswith("/"):
                raise ValueError(f"topic name must be absolute, got {topic!r}")
            if topic in self._connections:
                conn = self._connections[topic]
                if conn.msgtype != msgtype or conn.ext.offered_qos_profiles != [qos]:
                    raise ValueError(
                        f"topic {topic} was added as {conn.msgtype} "
                        f"({'latched' if conn.ext.offered_qos_profiles == [QOS_LATCHED] else 'not latched'})"
                    )
                return
            expected = EXPECTED_TYPES.get(topic)
            if expected is not None and msgtype != expected:
                raise ValueError(f"topic {topic} carries {expected} in the R2R stack, not {msgtype}")
            ts = _typestore()
            if msgtype not in ts.types:
                raise ValueError(f"message type {msgtype!r} is unknown to the rosbags Jazzy typestore")
            self._connections[topic] = self._writer.add_connection(
                topic, msgtype, typestore=ts, offered_qos_profiles=[qos]
            )

    def _connection(self, topic: str, msgtype: str):
        conn = self._connections.get(topic)
        if conn is None:
            self.add_topic(topic, msgtype)
            conn = self._connections[topic]
        elif conn.msgtype != msgtype:
            raise ValueError(f"topic {topic} was added as {conn.msgtype}, cannot write a {msgtype}")
        return conn

    # -- writing -----------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise BagError(self.path, "the writer is closed")

    def _write(self, conn, timestamp_ns: int, data: bytes) -> None:
        # Caller holds the lock.
        if self._pending_parameters is not None:
            data_p, self._pending_parameters = self._pending_parameters, None
            self._writer.write(self._connections[TOPIC_RUN_PARAMETERS], int(timestamp_ns), data_p)
            self._count += 1
        self._writer.write(conn, int(timestamp_ns), data)
        self._count += 1
        if self.flush_interval_s is not None:
            self._unflushed += len(data)
            now = time.monotonic()
            if now - self._last_flush >= self.flush_interval_s or (
                self._unflushed >= _SQLITE_FLUSH_BYTES and self.storage == "sqlite3"
            ):
                self._flush()
                self._last_flush = now

    def write_raw(self, topic: str, timestamp_ns: int, cdr: bytes) -> None:
        """Write one serialized message.

        Parameters
        ----------
        topic : str
            A topic declared with :meth:`add_topic`.
        timestamp_ns : int
            Log (receive) time, ns.
        cdr : bytes
            CDR bytes as ``rclpy.serialization.serialize_message`` or a raw
            subscription produce them.

        Raises
        ------
        BagError
            If the topic was not added or the bytes do not decode as its type.

        Notes
        -----
        The message is decoded to check it, and bytes after its last field
        (the uninitialized tail ``serialize_message`` leaves when a float64
        sequence is empty, see the module notes) are dropped, keeping the
        4-byte alignment padding.  The values are not changed.
        """
        with self._lock:
            self._check_open()
            conn = self._connections.get(topic)
            if conn is None:
                raise BagError(self.path, f"topic {topic} was not added; call add_topic({topic!r}, <msgtype>) first")
            cdr = bytes(cdr)
            try:
                end = self._message_end(topic, conn.msgtype, cdr)
            except (ValueError, _Malformed) as exc:
                raise BagError(
                    self.path, f"write_raw: {len(cdr)} bytes on {topic} do not decode as {conn.msgtype}: {exc}"
                ) from None
            keep = min(len(cdr), _align(end, 4))
            if keep < len(cdr):
                cdr = cdr[:keep]
            self._write(conn, timestamp_ns, cdr)

    def _message_end(self, topic: str, msgtype: str, cdr: bytes) -> int:
        if msgtype == JOINT_STATE and cdr[0:2] == _CDR_LE:
            codec = self._raw_codecs.get(topic)
            if codec is not None and codec.matches(cdr):
                return codec.size
            layout = _joint_state_layout(cdr)
            self._raw_codecs[topic] = _JointStateCodec(cdr, layout)
            return layout.end
        if msgtype == CLOCK and cdr[0:2] == _CDR_LE and len(cdr) >= 12:
            return 12
        return _deserialize_tolerant(cdr, msgtype)[1]

    def write_joint_state(
        self,
        topic: str,
        stamp_ns: int,
        names: Sequence[str],
        position: Sequence[float] = (),
        velocity: Sequence[float] = (),
        effort: Sequence[float] = (),
        *,
        timestamp_ns: Optional[int] = None,
    ) -> None:
        """Write one ``sensor_msgs/msg/JointState``.

        Parameters
        ----------
        topic : str
            Topic; added as a non-latched JointState topic if new.
        stamp_ns : int
            ``header.stamp`` (sample time), ns.
        names : sequence of str
            ``name`` (joint or signal labels).
        position, velocity, effort : sequence of float
            Values, each empty or as long as ``names``.
        timestamp_ns : int, optional
            Log time, ns; defaults to ``stamp_ns``.

        Notes
        -----
        The bytes are those of the rosbags typestore serializer
        (``Stores.ROS2_JAZZY``): the first message of every layout (names and
        array sizes) is serialized by rosbags and the following ones are packed
        into that template, which is checked to give identical bytes.  rclpy
        reads them with the same values (only the alignment padding, zero here,
        may differ from rclpy's own output).
        """
        with self._lock:
            self._check_open()
            conn = self._connection(topic, JOINT_STATE)
            sec, nsec = _split_stamp(stamp_ns)
            names = tuple(names)
            n = len(names)
            widths = (len(position), len(velocity), len(effort))
            for field, width in zip(("position", "velocity", "effort"), widths):
                if width not in (0, n):
                    raise ValueError(
                        f"{topic}: {field} has {width} values for {n} names {list(names)}; "
                        "it must be empty or one value per name"
                    )
            key = (names, widths)
            codec = self._codecs.get(key, False)
            if codec is False:
                data = _serialize_joint_state_rosbags(sec, nsec, names, position, velocity, effort)
                codec = _JointStateCodec(data, _joint_state_layout(data))
                if codec.encode(sec, nsec, position, velocity, effort) != data:  # pragma: no cover
                    codec = None  # never seen; fall back to rosbags for this layout
                self._codecs[key] = codec
            elif codec is None:  # pragma: no cover
                data = _serialize_joint_state_rosbags(sec, nsec, names, position, velocity, effort)
            else:
                data = codec.encode(sec, nsec, position, velocity, effort)
            self._write(conn, stamp_ns if timestamp_ns is None else timestamp_ns, data)

    def write_clock(self, stamp_ns: int) -> None:
        """Write one ``rosgraph_msgs/msg/Clock`` on ``/clock`` (log time = clock time).

        Parameters
        ----------
        stamp_ns : int
            Clock time, ns.
        """
        with self._lock:
            self._check_open()
            conn = self._connection(TOPIC_CLOCK, CLOCK)
            sec, nsec = _split_stamp(stamp_ns)
            self._write(conn, stamp_ns, b"\x00\x01\x00\x00" + _STAMP.pack(sec, nsec))

    def write_string(self, topic: str, timestamp_ns: int, text: str) -> None:
        """Write one ``std_msgs/msg/String`` on ``topic`` (added as non-latched if new)."""
        ts = _typestore()
        msg = ts.types[STRING](data=text)
        data = bytes(ts.serialize_cdr(msg, STRING, little_endian=True))
        with self._lock:
            self._check_open()
            conn = self._connection(topic, STRING)
            self._write(conn, int(timestamp_ns), data)

    # -- flushing and closing ----------------------------------------------------------
    def flush(self) -> None:
        """Make everything written so far survive a kill of this process.

        MCAP: the pending chunk is written to the file (a smaller chunk);
        sqlite3: the transaction is committed.  Not an ``fsync``.
        """
        with self._lock:
            self._check_open()
            self._flush()
            self._last_flush = time.monotonic()

    def _flush(self) -> None:
        self._unflushed = 0
        # Reaches into rosbags 0.11.9 storage writers (McapWriter.close_chunk,
        # Sqlite3Writer.conn); guarded so that another rosbags version only loses
        # the flushing.
        storage = self._writer.storage
        if storage is None:
            return
        chunk = getattr(storage, "chunk", None)
        if chunk is not None and hasattr(storage, "close_chunk"):
            if chunk.msgs:
                storage.close_chunk()
            storage.bio.flush()
        elif hasattr(storage, "conn"):
            storage.conn.commit()

    def close(self) -> None:
        """Finish the bag (MCAP summary/footer, ``metadata.yaml``).  Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                if self._pending_parameters is not None:
                    data, self._pending_parameters = self._pending_parameters, None
                    self._writer.write(self._connections[TOPIC_RUN_PARAMETERS], 0, data)
                    self._count += 1
                self._writer.close()
            except BaseException:  # also KeyboardInterrupt: abort, then re-raise it
                try:
                    self._writer.abort()
                finally:
                    raise


# --------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class TopicData:
    """All messages of one JointState (or Clock) topic as numpy arrays.

    Attributes
    ----------
    topic : str
        Topic name.
    msgtype : str
        Message type.
    names : tuple of str
        ``name`` of the first message (every message has the same).
    stamp : numpy.ndarray
        ``header.stamp`` in s, float64, shape (n,) (for ``/clock``: the clock).
    stamp_ns : numpy.ndarray
        ``header.stamp`` in ns, int64, shape (n,).
    log_time_ns : numpy.ndarray
        Bag log (receive) time in ns, int64, shape (n,).
    position, velocity, effort : numpy.ndarray
        float64, shape (n, len(names)), or (n, 0) when the field is empty.

    Notes
    -----
    Messages are in bag (log time) order.  ``stamp`` is exact for sim time;
    for wall-clock stamps (~1.7e9 s) float64 resolves only ~0.2 us, use
    ``stamp_ns`` when that matters.
    """

    topic: str
    msgtype: str
    names: Tuple[str, ...]
    stamp: np.ndarray
    stamp_ns: np.ndarray
    log_time_ns: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    def __len__(self) -> int:
        return int(self.stamp_ns.shape[0])

    def __repr__(self) -> str:
        widths = "/".join(str(getattr(self, f).shape[1]) for f in ("position", "velocity", "effort"))
        return f"TopicData({self.topic!r}, {self.msgtype}, {len(self)} msgs, names={self.names}, p/v/e widths {widths})"

    def signal(self, label: str, field: str = "effort") -> np.ndarray:
        """One column as a 1-D array.

        Parameters
        ----------
        label : str
            One of :attr:`names`.
        field : {"effort", "position", "velocity"}
            Which array.

        Raises
        ------
        KeyError
            Unknown label (the message lists the labels).
        ValueError
            Unknown field, or the field is empty on this topic.
        """
        if field not in ("position", "velocity", "effort"):
            raise ValueError(f"field must be 'position', 'velocity' or 'effort', not {field!r}")
        try:
            index = self.names.index(label)
        except ValueError:
            raise KeyError(f"topic {self.topic} has no signal {label!r}; it has: {', '.join(self.names)}") from None
        values = getattr(self, field)
        if values.shape[1] == 0:
            raise ValueError(f"topic {self.topic} carries no {field} values")
        return values[:, index]


class _ClockFormat:
    """Fixed layout of a little-endian CDR rosgraph_msgs/Clock."""

    size = 12
    dtype = np.dtype({"names": ["sec", "nsec"], "formats": ["<i4", "<u4"], "offsets": [4, 8], "itemsize": 12})
    columns: Tuple[Tuple[str, int, int], ...] = ()

    @staticmethod
    def matches(raw: bytes) -> bool:
        return len(raw) >= 12 and raw[0:2] == _CDR_LE


class _Accumulator:
    """Collects the messages of one topic into growing numpy buffers.

    Messages of the current layout are kept as bytes in a block of at most
    ``_BLOCK`` messages, which is decoded at once with a structured numpy dtype
    and copied into buffers preallocated from the bag's message count.
    """

    def __init__(self, path, topic: str, msgtype: str, capacity: int) -> None:
        self.path = path
        self.topic = topic
        self.msgtype = msgtype
        self.capacity = max(int(capacity), 16)
        self.n = 0
        self.names: Optional[Tuple[str, ...]] = None
        self.widths: Optional[Tuple[int, int, int]] = None
        self.fmt: Any = None
        self.raws: List[bytes] = []
        self.logs: List[int] = []
        self.stamp_ns = np.empty(0, np.int64)
        self.log_ns = np.empty(0, np.int64)
        self.values = np.empty((0, 0))
        if msgtype == CLOCK:
            self._start((), (0, 0, 0))
            self.fmt = _ClockFormat

    def _start(self, names: Tuple[str, ...], widths: Tuple[int, int, int]) -> None:
        self.names, self.widths = names, widths
        self.stamp_ns = np.empty(self.capacity, np.int64)
        self.log_ns = np.empty(self.capacity, np.int64)
        self.values = np.empty((self.capacity, sum(widths)), np.float64)

    def add(self, log_ns: int, raw: bytes) -> None:
        fmt = self.fmt
        if fmt is not None and fmt.matches(raw):
            self.raws.append(raw if len(raw) == fmt.size else raw[: fmt.size])
            self.logs.append(log_ns)
            if len(self.raws) >= _BLOCK:
                self.flush()
        else:
            self._slow(log_ns, raw)

    def _index(self) -> int:
        return self.n + len(self.raws)

    def _check(self, names: Tuple[str, ...], widths: Tuple[int, int, int]) -> None:
        if self.names is None:
            n = len(names)
            for field, width in zip(("position", "velocity", "effort"), widths):
                if width not in (0, n):
                    raise BagError(
                        self.path,
                        f"topic {self.topic}: message 0 has {width} {field} values for {n} names {list(names)}",
                    )
            self._start(names, widths)
            return
        if names != self.names:
            raise BagError(
                self.path,
                f"topic {self.topic}: message {self._index()} has names {list(names)} but the first "
                f"message had {list(self.names)}; read_bag needs one name set per topic",
            )
        if widths != self.widths:
            raise BagError(
                self.path,
                f"topic {self.topic}: message {self._index()} has {widths} position/velocity/effort "
                f"values but the first message had {self.widths}",
            )

    def _slow(self, log_ns: int, raw: bytes) -> None:
        """A message of a new layout (or big endian): check it, then decode it."""
        if self.msgtype == JOINT_STATE:
            try:
                layout = _joint_state_layout(raw)
            except _Malformed:
                layout = None
            if layout is not None:
                self._check(layout.names, tuple(c for _, c in layout.arrays))
                self.flush()  # the block holds messages of the previous layout
                self.fmt = _JointStateCodec(raw, layout)
                self.raws.append(raw[: self.fmt.size])
                self.logs.append(log_ns)
                return
        try:
            msg, _ = _deserialize_tolerant(raw, self.msgtype)
        except ValueError as exc:
            raise BagError(self.path, f"topic {self.topic}: message {self._index()} {exc}") from None
        if self.msgtype == CLOCK:
            stamp, values = msg.clock, []
        else:
            arrays = (msg.position, msg.velocity, msg.effort)
            self._check(tuple(msg.name), tuple(len(a) for a in arrays))
            stamp, values = msg.header.stamp, np.concatenate(arrays)
        self.flush()
        self._reserve(1)
        self.stamp_ns[self.n] = stamp.sec * 1_000_000_000 + stamp.nanosec
        self.log_ns[self.n] = log_ns
        self.values[self.n] = values
        self.n += 1

    def _reserve(self, k: int) -> None:
        end = self.n + k
        if end > self.capacity:
            self.capacity = max(end, 2 * self.capacity)
            self.stamp_ns = np.resize(self.stamp_ns, self.capacity)
            self.log_ns = np.resize(self.log_ns, self.capacity)
            self.values = np.resize(self.values, (self.capacity, self.values.shape[1]))

    def flush(self) -> None:
        if not self.raws:
            return
        k = len(self.raws)
        self._reserve(k)
        end = self.n + k
        block = np.frombuffer(b"".join(self.raws), dtype=self.fmt.dtype)
        self.stamp_ns[self.n : end] = block["sec"].astype(np.int64) * 1_000_000_000 + block["nsec"]
        for field, c0, c1 in self.fmt.columns:
            self.values[self.n : end, c0:c1] = block[field]
        self.log_ns[self.n : end] = self.logs
        self.n = end
        self.raws.clear()
        self.logs.clear()

    def result(self) -> TopicData:
        self.flush()
        n = self.n
        names = self.names if self.names is not None else ()
        widths = self.widths if self.widths is not None else (0, 0, 0)
        values = self.values[:n] if self.values.shape[0] else np.empty((0, sum(widths)))
        cols = np.cumsum((0,) + widths)
        stamp_ns = self.stamp_ns[:n].copy()
        return TopicData(
            topic=self.topic,
            msgtype=self.msgtype,
            names=names,
            stamp=stamp_ns / 1e9,
            stamp_ns=stamp_ns,
            log_time_ns=self.log_ns[:n].copy(),
            position=values[:, cols[0] : cols[1]].copy(),
            velocity=values[:, cols[1] : cols[2]].copy(),
            effort=values[:, cols[2] : cols[3]].copy(),
        )


def _storage_files(path: Path) -> List[Path]:
    return sorted(p for p in path.iterdir() if p.suffix in (".mcap", ".db3") and p.is_file())


def _diagnose_no_metadata(path: Path) -> str:
    """Explain why a directory without metadata.yaml cannot be read."""
    files = _storage_files(path)
    if not files:
        return "not a rosbag2 bag: no metadata.yaml and no .mcap or .db3 storage file"
    parts = []
    for f in files:
        journal = f.with_name(f.name + "-journal")
        if f.suffix == ".db3" and journal.exists() and journal.stat().st_size:
            parts.append(
                f"{f.name} has a hot journal (the uncommitted transaction of a killed writer), "
                "so its content is inconsistent until the journal is rolled back"
            )
            continue
        try:
            with Reader(f) as reader:
                count = reader.message_count
            if count:
                parts.append(f"{f.name} is complete ({count} messages) and can be read directly: read_bag({str(f)!r})")
            else:
                parts.append(f"{f.name} can be opened but holds no message (nothing was written or committed)")
        except Exception as exc:  # noqa: BLE001 - reported to the user
            reason = str(exc) or type(exc).__name__
            if f.suffix == ".mcap":
                parts.append(
                    f"rosbags cannot read {f.name} either ({reason} -- the MCAP summary and footer "
                    "are written only by close())"
                )
            else:
                parts.append(f"rosbags cannot read {f.name} either ({reason})")
    return (
        "unfinished bag: metadata.yaml is missing (was the writer killed before close()?); "
        + "; ".join(parts)
        + f"; recover_bag({str(path)!r}) rebuilds a readable bag from what was completely written"
    )


def _not_a_count(value: Any) -> bool:
    return isinstance(value, bool) or not isinstance(value, int) or value < 0


#: Integer entries of a rosbag2 metadata.yaml (``rosbag2_bagfile_information`` and each
#: of its ``files``): key path -> what it is.
_METADATA_INTEGERS = (("message_count",), ("duration", "nanoseconds"),
                      ("starting_time", "nanoseconds_since_epoch"))


def _check_metadata_counts(meta: Path) -> None:
    """Refuse message counts, durations and start times in metadata.yaml that are not
    non-negative integers, naming the file and the key.

    rosbags takes them as they are (a count of ``abc`` became a TypeError deep in its
    reader).  The counts are not trusted beyond that: the analysis counts the messages
    it reads.  A file that is not YAML at all is left to rosbags (its error is reported).
    """
    try:
        doc = yaml.safe_load(meta.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        return
    damaged = "(metadata.yaml damaged or edited by hand?)"

    def check(entry: Mapping[str, Any], where: str) -> None:
        for keys in _METADATA_INTEGERS:
            node: Any = entry
            for k in keys:
                if not isinstance(node, dict) or k not in node:
                    node = _ABSENT
                    break
                node = node[k]
            if node is not _ABSENT and _not_a_count(node):
                raise BagError(meta, f"{where}.{'.'.join(keys)} is {node!r}, not a "
                                     f"non-negative integer {damaged}")

    root = "rosbag2_bagfile_information"
    check(info, root)
    for section in ("files", "topics_with_message_count"):
        entries = info.get(section)
        if entries is None:
            continue
        if not isinstance(entries, list):
            raise BagError(meta, f"{root}.{section} is a {type(entries).__name__}, not a "
                                 f"list {damaged}")
        for i, entry in enumerate(entries):
            if not isinstance(entry, dict):
                raise BagError(meta, f"{root}.{section}[{i}] is {entry!r}, not a mapping "
                                     f"{damaged}")
            name = entry.get("path")
            if section == "topics_with_message_count":
                tm = entry.get("topic_metadata")
                name = tm.get("name") if isinstance(tm, dict) else None
            check(entry, f"{root}.{section}[{i}]" + (f" ({name})" if name else ""))


_ABSENT = object()


def _open_reader(path: PathLike) -> Tuple[Path, Reader]:
    """Open a bag with rosbags, turning every failure into a BagError."""
    p = Path(path)
    if p.name == "metadata.yaml" and p.is_file():
        p = p.parent
    if not os.path.lexists(p):
        raise BagError(p, "no such file or directory")
    if p.is_dir():
        if not (p / "metadata.yaml").is_file():
            raise BagError(p, _diagnose_no_metadata(p))
        _check_metadata_counts(p / "metadata.yaml")
    elif p.suffix not in (".mcap", ".db3"):
        raise BagError(p, "not a rosbag2 bag: expected a bag directory or a .mcap/.db3 file")
    try:
        reader = Reader(p)
        reader.open()
    except Exception as exc:  # ReaderError, OSError, apsw/sqlite errors, bad YAML, ...
        raise BagError(p, _explain_open_error(p, exc)) from None
    return p, reader


def _explain_open_error(p: Path, exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if "File magic is invalid" in text:  # the start magic: not a truncation, not recoverable
        return f"not an MCAP file: it does not start with the MCAP magic ({text})"
    if "magic" in text or "Truncated" in text or "footer" in text.lower():
        folder = p if p.is_dir() else p.parent  # recover_bag works on the bag directory
        return (
            f"storage file is truncated or unfinished ({text}); "
            f"recover_bag({str(folder)!r}) rebuilds a readable bag from the complete chunks"
        )
    return f"cannot be opened by rosbags: {text}"


def _check_type(path: Path, topic: str, msgtype: str) -> None:
    expected = EXPECTED_TYPES.get(topic)
    if expected is not None and msgtype != expected:
        raise BagError(path, f"topic {topic} has type {msgtype}, but the R2R stack publishes {expected} on it")


def read_bag(path: PathLike, topics: Optional[Iterable[str]] = None) -> Dict[str, TopicData]:
    """Read JointState (and Clock) topics of a bag into numpy arrays.

    Parameters
    ----------
    path : str or path-like
        Bag directory (or a single ``.mcap``/``.db3`` file).
    topics : iterable of str, optional
        Topics to read.  Default: every ``sensor_msgs/msg/JointState`` and
        ``rosgraph_msgs/msg/Clock`` topic of the bag.

    Returns
    -------
    dict of str to TopicData
        In the order of ``topics`` (default: sorted by name).

    Raises
    ------
    BagError
        Missing path, not a bag, unfinished/truncated bag, a requested topic
        absent, a topic of another type than the stack uses on it, a type
        read_bag cannot decode, a message that does not decode, or a topic
        whose names or array sizes change.

    Notes
    -----
    The bag is streamed once; messages are decoded in blocks into numpy
    buffers preallocated from the message counts of the bag metadata.
    """
    p, reader = _open_reader(path)
    try:
        available = reader.topics
        if topics is None:
            for name, info in available.items():
                if info.msgtype is not None:
                    _check_type(p, name, info.msgtype)
            selected = sorted(n for n, i in available.items() if i.msgtype in _READABLE_TYPES)
        else:
            selected = list(dict.fromkeys([topics] if isinstance(topics, str) else topics))
            for name in selected:
                if name not in available:
                    have = ", ".join(f"{t} ({i.msgtype})" for t, i in sorted(available.items())) or "no topics"
                    raise BagError(p, f"bag has no topic {name}; it has: {have}")
                msgtype = available[name].msgtype
                if msgtype is None:
                    raise BagError(p, f"topic {name} has connections of several types")
                _check_type(p, name, msgtype)
                if msgtype not in _READABLE_TYPES:
                    hint = "; use read_run_parameters()" if name == TOPIC_RUN_PARAMETERS else ""
                    raise BagError(
                        p,
                        f"topic {name} has type {msgtype}, which read_bag cannot decode "
                        f"(it reads {JOINT_STATE} and {CLOCK}){hint}",
                    )
        accs = {
            name: _Accumulator(p, name, available[name].msgtype, available[name].msgcount) for name in selected
        }
        conns = [c for name in selected for c in available[name].connections]
        if conns:
            try:
                for conn, log_ns, raw in reader.messages(connections=conns):
                    accs[conn.topic].add(log_ns, raw)
            except BagError:
                raise
            except Exception as exc:  # ReaderError, sqlite errors, ...
                raise BagError(p, f"reading messages failed: {exc}") from None
        return {name: acc.result() for name, acc in accs.items()}
    finally:
        reader.close()


def first_joint_names(path: PathLike, topics: Iterable[str]) -> Dict[str, Tuple[str, ...]]:
    """``name`` of the first message of each JointState topic in ``topics`` (topics the
    bag lacks or without a message are left out); the bag is read only until each
    topic's first message.

    Raises
    ------
    BagError
        The bag cannot be read, a topic is not JointState, or a message does not decode.
    """
    p, reader = _open_reader(path)
    try:
        available = reader.topics
        wanted = [t for t in dict.fromkeys(topics) if t in available]
        for name in wanted:
            if available[name].msgtype != JOINT_STATE:
                raise BagError(p, f"topic {name} has type {available[name].msgtype}, not "
                                  f"{JOINT_STATE}")
        conns = [c for name in wanted for c in available[name].connections]
        out: Dict[str, Tuple[str, ...]] = {}
        if not conns:
            return out
        try:
            for conn, _log, raw in reader.messages(connections=conns):
                if conn.topic in out:
                    continue
                try:
                    msg, _ = _deserialize_tolerant(raw, JOINT_STATE)
                except ValueError as exc:
                    raise BagError(p, f"topic {conn.topic}: message 0 {exc}") from None
                out[conn.topic] = tuple(msg.name)
                if len(out) == len(wanted):
                    break
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - rosbags ReaderError, sqlite errors, ...
            raise BagError(p, f"reading messages failed: {exc}") from None
        return out
    finally:
        reader.close()


def _metadata_yaml(p: Path) -> Dict[str, Any]:
    meta = p / "metadata.yaml" if p.is_dir() else None
    if meta is None or not meta.is_file():
        return {}
    try:
        data = yaml.safe_load(meta.read_text())
        return data.get("rosbag2_bagfile_information", {}) or {}
    except (yaml.YAMLError, AttributeError, OSError):
        return {}


def read_run_parameters(path: PathLike) -> Dict[str, Any]:
    """Return the flat run parameter dict stored in a bag.

    Taken from the first ``/r2r/run_parameters`` message, or else from the
    metadata ``custom_data`` key ``r2r.run_parameters``.

    Raises
    ------
    BagError
        If the bag cannot be read or holds no run parameters.
    """
    p, reader = _open_reader(path)
    try:
        info = reader.topics.get(TOPIC_RUN_PARAMETERS)
        if info is not None and info.msgcount:
            _check_type(p, TOPIC_RUN_PARAMETERS, info.msgtype or "several types")
            for _conn, _log, raw in reader.messages(connections=info.connections):
                try:
                    msg, _ = _deserialize_tolerant(raw, STRING)
                except ValueError as exc:
                    raise BagError(p, f"{TOPIC_RUN_PARAMETERS}: {exc}") from None
                return _load_parameters(p, msg.data, TOPIC_RUN_PARAMETERS)
    finally:
        reader.close()
    custom = _metadata_yaml(p).get("custom_data") or {}
    if CUSTOM_KEY_PARAMETERS in custom:
        return _load_parameters(p, custom[CUSTOM_KEY_PARAMETERS], "metadata custom_data")
    raise BagError(p, f"bag holds no run parameters (no {TOPIC_RUN_PARAMETERS} message, no custom_data)")


def _qos_dict(q: Qos) -> Dict[str, Any]:
    return {
        "history": q.history.name.lower(),
        "depth": q.depth,
        "reliability": q.reliability.name.lower(),
        "durability": q.durability.name.lower(),
    }


def bag_summary(path: PathLike) -> Dict[str, Any]:
    """Summarize a bag.

    Returns
    -------
    dict
        ``path``, ``storage``, ``ros_distro``, ``message_count``,
        ``start_time_ns``, ``end_time_ns``, ``duration_s`` (log time span),
        ``topics`` (``{topic: {"type", "count", "qos"}}``), ``files`` with
        sizes in bytes, ``size_bytes``, ``custom_data``, ``description`` and
        ``parameters`` (the run parameters, or None).
    """
    p, reader = _open_reader(path)
    try:
        topics = {
            name: {
                "type": info.msgtype,
                "count": info.msgcount,
                "qos": [_qos_dict(q) for c in info.connections for q in c.ext.offered_qos_profiles],
            }
            for name, info in sorted(reader.topics.items())
        }
        count = reader.message_count
        start = reader.start_time if count else None
        end = reader.end_time - 1 if count else None
        distro = reader.ros_distro
    finally:
        reader.close()
    meta = _metadata_yaml(p)
    files = _storage_files(p) if p.is_dir() else [p]
    storage = meta.get("storage_identifier") or {".mcap": "mcap", ".db3": "sqlite3"}.get(files[0].suffix, "")
    custom = meta.get("custom_data") or {}
    try:
        params: Optional[Dict[str, Any]] = read_run_parameters(p)
    except BagError:
        params = None
    return {
        "path": str(p),
        "storage": storage,
        "ros_distro": distro,
        "message_count": count,
        "start_time_ns": start,
        "end_time_ns": end,
        "duration_s": (end - start) / 1e9 if count else 0.0,
        "topics": topics,
        "files": {f.name: f.stat().st_size for f in files},
        "size_bytes": sum(f.stat().st_size for f in files),
        "custom_data": dict(custom),
        "description": custom.get(CUSTOM_KEY_DESCRIPTION, ""),
        "parameters": params,
    }


# --------------------------------------------------------------------------------------
# Recovery of bags left unfinished by a killed writer
# --------------------------------------------------------------------------------------
_MCAP_MAGIC = b"\x89MCAP0\r\n"


class _McapScan:
    """Sequential, tolerant scan of an MCAP file that may end in the middle of a record."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.size = path.stat().st_size
        self.chunks_ok = 0
        self.chunks_bad = 0
        self.valid_end = 0
        self.torn_tail = 0
        self.finished = False

    def records(self) -> Iterator[Tuple[int, bytes]]:
        """Yield (opcode, body) of data records, chunk contents inlined."""
        from rosbags.rosbag2.storage_mcap import decompress  # rosbags' zstd/lz4 dispatch

        with self.path.open("rb") as f:
            if f.read(8) != _MCAP_MAGIC:
                raise BagError(self.path, "not an MCAP file (bad magic)")
            self.valid_end = 8
            while True:
                head = f.read(9)
                if len(head) < 9:
                    break
                op = head[0]
                (length,) = struct.unpack("<Q", head[1:])
                if length > self.size:
                    break
                body = f.read(length)
                if len(body) < length:
                    break
                self.valid_end = f.tell()
                if op == 0x06:  # chunk
                    try:
                        _s, _e, usize, crc = struct.unpack_from("<QQQI", body, 0)
                        (clen,) = _U32.unpack_from(body, 28)
                        compression = body[32 : 32 + clen].decode()
                        (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
                        data = body[40 + clen : 40 + clen + rlen]
                        inner = decompress(data, compression, usize, crc)
                    except Exception:  # noqa: BLE001 - a damaged chunk is skipped and counted
                        self.chunks_bad += 1
                        continue
                    self.chunks_ok += 1
                    pos = 0
                    while pos + 9 <= len(inner):
                        iop = inner[pos]
                        (ilen,) = struct.unpack_from("<Q", inner, pos + 1)
                        yield iop, inner[pos + 9 : pos + 9 + ilen]
                        pos += 9 + ilen
                elif op in (0x03, 0x04, 0x05):
                    yield op, body
                elif op in (0x0F, 0x02):  # data end / footer: the summary follows
                    self.finished = True
                    break
            self.torn_tail = 0 if self.finished else self.size - self.valid_end


def _read_str(buf: bytes, pos: int) -> Tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    return buf[pos + 4 : pos + 4 + n].decode(), pos + 4 + n


def _mcap_source(files: List[Path], scans: List[_McapScan]) -> Iterator[Tuple[str, Any]]:
    """Yield ("connection", (key, topic, msgtype, msgdef, qos)) and ("message", (key, t, data))."""
    for f in files:
        scan = _McapScan(f)
        scans.append(scan)
        schemas: Dict[int, Tuple[str, str]] = {}
        channels: Dict[int, Any] = {}
        for op, body in scan.records():
            if op == 0x03:
                (sid,) = struct.unpack_from("<H", body, 0)
                name, pos = _read_str(body, 2)
                _enc, pos = _read_str(body, pos)
                (n,) = _U32.unpack_from(body, pos)
                schemas[sid] = (name, body[pos + 4 : pos + 4 + n].decode())
            elif op == 0x04:
                cid, sid = struct.unpack_from("<HH", body, 0)
                topic, pos = _read_str(body, 4)
                _enc, pos = _read_str(body, pos)
                (mlen,) = _U32.unpack_from(body, pos)
                meta, mpos, mend = {}, pos + 4, pos + 4 + mlen
                while mpos < mend:
                    k, mpos = _read_str(body, mpos)
                    v, mpos = _read_str(body, mpos)
                    meta[k] = v
                if sid not in schemas:
                    continue
                msgtype, msgdef = schemas[sid]
                qos = parse_qos(meta.get("offered_qos_profiles", ""))
                key = (str(f), cid)
                channels[cid] = key
                yield "connection", (key, topic, msgtype, msgdef, qos)
            elif op == 0x05:
                cid, _seq, log_time = struct.unpack_from("<HIQ", body, 0)
                if cid in channels:
                    yield "message", (channels[cid], log_time, body[22:])
                else:
                    yield "orphan", None


def _sqlite_source(files: List[Path]) -> Iterator[Tuple[str, Any]]:
    for f in files:
        # A read-write open rolls back the hot journal of a killed writer.
        con = sqlite3.connect(str(f))
        try:
            con.execute("PRAGMA integrity_check").fetchall()
            defs = {}
            try:
                for typ, enc, text in con.execute(
                    "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
                ):
                    defs[typ] = text
            except sqlite3.Error:
                pass
            for tid, name, typ, qos_text in con.execute(
                "SELECT id, name, type, offered_qos_profiles FROM topics ORDER BY id"
            ):
                yield "connection", ((str(f), tid), name, typ, defs.get(typ), parse_qos(qos_text or ""))
            rows = con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id")
            while True:
                try:
                    row = rows.fetchone()
                except sqlite3.DatabaseError as exc:  # damaged page: keep what came before
                    yield "error", f"{f.name}: {exc}"
                    break
                if row is None:
                    break
                tid, stamp, data = row
                yield "message", ((str(f), tid), stamp, bytes(data))
        except sqlite3.DatabaseError as exc:
            raise BagError(f, f"sqlite3 cannot read it: {exc}") from None
        finally:
            con.close()


def recover_bag(path: PathLike, *, keep_original: bool = True) -> Dict[str, Any]:
    """Rebuild a readable bag from one whose writer was killed.

    The storage file(s) of the bag directory are scanned record by record;
    every complete MCAP chunk (or every committed sqlite3 row) is copied into a
    new, finished bag of the same storage that replaces the old one in
    ``path``, with a fresh ``metadata.yaml`` whose ``custom_data`` holds the run
    parameters again (taken from ``/r2r/run_parameters``) and a
    ``r2r.recovered`` note.

    Parameters
    ----------
    path : str or path-like
        Bag directory.
    keep_original : bool
        Keep the old storage file(s) as ``<name>.unfinished`` (and an old
        metadata.yaml as ``metadata.yaml.unfinished``); otherwise delete them.

    Returns
    -------
    dict
        ``recovered`` (False when the bag was readable already), ``messages``,
        ``topics`` (counts), ``chunks_ok``, ``chunks_bad``, ``torn_bytes``
        (bytes of the unfinished record at the end), ``orphans`` (messages
        whose channel record was lost), ``storage``, ``files``.

    Raises
    ------
    BagError
        If the path is not a bag directory or nothing can be recovered.
    """
    p = Path(path)
    if not p.is_dir():
        raise BagError(p, "recover_bag needs a bag directory")
    if (p / "metadata.yaml").is_file():
        try:
            with Reader(p) as reader:
                for _ in reader.messages():
                    pass
            return {"recovered": False, "messages": None, "reason": "bag is readable, nothing to recover"}
        except Exception:  # noqa: BLE001 - the bag is damaged: recover it
            pass
    files = _storage_files(p)
    if not files:
        raise BagError(p, "nothing to recover: no .mcap or .db3 file")
    suffixes = {f.suffix for f in files}
    if len(suffixes) > 1:
        raise BagError(p, "both .mcap and .db3 files present; cannot tell which is the bag")
    storage = "mcap" if suffixes == {".mcap"} else "sqlite3"
    old_meta = _metadata_yaml(p)

    work_root = p / ".r2r_recover"
    if work_root.exists():
        shutil.rmtree(work_root)
    work = work_root / p.name
    scans: List[_McapScan] = []
    source = _mcap_source(files, scans) if storage == "mcap" else _sqlite_source(files)
    ts = get_typestore(Stores.ROS2_JAZZY)  # private: unknown types get registered
    counts: Dict[str, int] = {}
    orphans = 0
    errors: List[str] = []
    params_text: Optional[str] = None
    writer = Writer(work, version=Writer.VERSION_LATEST, storage_plugin=_STORAGE_PLUGINS[storage])
    try:
        writer.open()
    except OSError as exc:
        shutil.rmtree(work_root, ignore_errors=True)
        raise BagError(p, _no_room_to_recover(exc)) from None
    try:
        conns: Dict[Any, Any] = {}
        topic_of: Dict[Any, str] = {}
        for kind, item in source:
            if kind == "connection":
                key, topic, msgtype, msgdef, qos = item
                if msgtype not in ts.types and msgdef:
                    try:
                        from rosbags.typesys import get_types_from_msg

                        ts.register(get_types_from_msg(msgdef, msgtype))
                    except Exception:  # noqa: BLE001
                        pass
                if msgtype in ts.types:
                    conn = writer.add_connection(topic, msgtype, typestore=ts, offered_qos_profiles=qos)
                else:
                    conn = writer.add_connection(
                        topic, msgtype, msgdef=msgdef or "", rihs01="RIHS01_" + "0" * 64, offered_qos_profiles=qos
                    )
                conns[key] = conn
                topic_of[key] = topic
                counts.setdefault(topic, 0)
            elif kind == "message":
                key, stamp, data = item
                writer.write(conns[key], stamp, data)
                topic = topic_of[key]
                counts[topic] += 1
                if topic == TOPIC_RUN_PARAMETERS and params_text is None:
                    try:
                        params_text = _deserialize_tolerant(data, STRING)[0].data
                    except ValueError:
                        pass
            elif kind == "error":
                errors.append(item)
            else:
                orphans += 1
        total = sum(counts.values())
        if total == 0:
            what = (
                "no complete chunk with messages (the writer was killed before its first chunk was written)"
                if storage == "mcap"
                else "no committed message (the writer was killed before its first commit)"
            )
            raise BagError(p, f"nothing to recover in {', '.join(f.name for f in files)}: {what}")
        for k, v in (old_meta.get("custom_data") or {}).items():
            writer.set_custom_data(str(k), str(v))
        if params_text is not None:
            writer.set_custom_data(CUSTOM_KEY_PARAMETERS, params_text)
        chunks_ok = sum(s.chunks_ok for s in scans)
        chunks_bad = sum(s.chunks_bad for s in scans)
        torn = sum(s.torn_tail for s in scans)
        writer.set_custom_data(
            CUSTOM_KEY_RECOVERED,
            f"recover_bag: {total} messages from {', '.join(f.name for f in files)}"
            + (f"; {chunks_ok} chunks read, {chunks_bad} damaged, {torn} torn bytes at the end" if scans else ""),
        )
        writer.close()
    except BaseException as exc:  # also KeyboardInterrupt: no half-written output left
        try:
            writer.abort()
        except Exception:  # noqa: BLE001 - e.g. no space left for the abort either
            pass
        finally:
            shutil.rmtree(work_root, ignore_errors=True)
        if isinstance(exc, OSError):
            raise BagError(p, _no_room_to_recover(exc)) from None
        raise
    try:
        new_files = _swap_in_recovered(p, files, work, keep_original)
    except OSError as exc:
        raise BagError(p, _no_room_to_recover(exc)) from None
    finally:
        shutil.rmtree(work_root, ignore_errors=True)
    return {
        "recovered": True,
        "storage": storage,
        "messages": total,
        "topics": counts,
        "chunks_ok": sum(s.chunks_ok for s in scans),
        "chunks_bad": sum(s.chunks_bad for s in scans),
        "torn_bytes": sum(s.torn_tail for s in scans),
        "orphans": orphans,
        "errors": errors,
        "files": sorted(new_files),
    }


def _no_room_to_recover(exc: OSError) -> str:
    return (f"cannot write the recovered bag next to the damaged one ({exc.strerror or exc}); "
            "copy the bag folder to a filesystem with room and run recover_bag on the copy")


def _swap_in_recovered(p: Path, files, work: Path, keep_original: bool) -> List[str]:
    """Replace the damaged storage files (and metadata) of ``p`` by the recovered ones."""
    for f in files:
        if keep_original:
            f.replace(f.with_name(f.name + ".unfinished"))
        else:
            f.unlink()
    meta = p / "metadata.yaml"
    if meta.exists():
        if keep_original:
            meta.replace(p / "metadata.yaml.unfinished")
        else:
            meta.unlink()
    new_files = []
    for f in work.iterdir():
        f.replace(p / f.name)
        new_files.append(f.name)
    return new_files


def read_strings(path: PathLike, topic: str) -> List[Tuple[int, str]]:
    """``(log_time_ns, data)`` of every ``std_msgs/msg/String`` message on ``topic``.

    Raises
    ------
    BagError
        If the bag cannot be read, has no such topic, or the topic is not a String.
    """
    p, reader = _open_reader(path)
    try:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            have = ", ".join(sorted({c.topic for c in reader.connections})) or "none"
            raise BagError(p, f"bag has no topic {topic}; it has: {have}")
        if any(c.msgtype != STRING for c in conns):
            raise BagError(p, f"topic {topic} is {conns[0].msgtype}, not {STRING}")
        out = []
        for _conn, log_time, raw in reader.messages(connections=conns):
            message, _end = _deserialize_tolerant(bytes(raw), STRING)
            out.append((int(log_time), message.data))
        return out
    finally:
        reader.close()
