"""Reading a bag: :func:`read_bag` into :class:`TopicData`, run parameters, summaries,
String topics."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Iterable, List, Mapping, NamedTuple, Optional, Tuple

import numpy as np
import yaml
from rosbags.interfaces import Qos
from rosbags.rosbag2 import Reader

from r2r_control.dataio import topics as _topics
from r2r_control.dataio.cdr import CDR_LE as _CDR_LE
from r2r_control.dataio.cdr import JointStateCodec as _JointStateCodec
from r2r_control.dataio.cdr import Malformed as _Malformed
from r2r_control.dataio.cdr import joint_state_layout as _joint_state_layout

from r2r_control.dataio.bagio.conventions import (
    BagError,
    CLOCK,
    CUSTOM_KEY_DESCRIPTION,
    CUSTOM_KEY_PARAMETERS,
    EXPECTED_TYPES,
    JOINT_STATE,
    PathLike,
    STRING,
    TOPIC_RUN_PARAMETERS,
    _BLOCK,
    _READABLE_TYPES,
    _deserialize_tolerant,
    _load_parameters,
)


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
        widths = "/".join(str(getattr(self, f).shape[1])
                          for f in ("position", "velocity", "effort"))
        return (f"TopicData({self.topic!r}, {self.msgtype}, {len(self)} msgs, "
                f"names={self.names}, p/v/e widths {widths})")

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
            raise KeyError(f"topic {self.topic} has no signal {label!r}; it has: "
                           f"{', '.join(self.names)}") from None
        values = getattr(self, field)
        if values.shape[1] == 0:
            raise ValueError(f"topic {self.topic} carries no {field} values")
        return values[:, index]


class _ClockFormat:
    """Fixed layout of a little-endian CDR rosgraph_msgs/Clock."""

    size = 12
    dtype = np.dtype({"names": ["sec", "nsec"], "formats": ["<i4", "<u4"], "offsets": [4, 8],
                      "itemsize": 12})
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
                        f"topic {self.topic}: message 0 has {width} {field} values for {n} "
                        f"names {list(names)}",
                    )
            self._start(names, widths)
            return
        if names != self.names:
            raise BagError(
                self.path,
                f"topic {self.topic}: message {self._index()} has names {list(names)} "
                "but the first "
                f"message had {list(self.names)}; read_bag needs one name set per topic",
            )
        if widths != self.widths:
            raise BagError(
                self.path,
                f"topic {self.topic}: message {self._index()} has {widths} "
                "position/velocity/effort "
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
            raise BagError(self.path,
                           f"topic {self.topic}: message {self._index()} {exc}") from None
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
                parts.append(f"{f.name} is complete ({count} messages) and can be read "
                             f"directly: read_bag({str(f)!r})")
            else:
                parts.append(f"{f.name} can be opened but holds no message (nothing was "
                             "written or committed)")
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
        raise BagError(path, f"topic {topic} has type {msgtype}, but the R2R stack "
                             f"publishes {expected} on it")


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
                    have = ", ".join(f"{t} ({i.msgtype})"
                                     for t, i in sorted(available.items())) or "no topics"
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
            name: _Accumulator(p, name, available[name].msgtype, available[name].msgcount)
            for name in selected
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
    raise BagError(p, f"bag holds no run parameters (no {TOPIC_RUN_PARAMETERS} message, "
                      "no custom_data)")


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
    storage = (meta.get("storage_identifier")
               or {".mcap": "mcap", ".db3": "sqlite3"}.get(files[0].suffix, ""))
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


def read_strings(path: PathLike, topic: str) -> List[Tuple[int, str]]:
    """``(log_time_ns, data)`` of every ``std_msgs/msg/String`` message on ``topic``.

    Raises
    ------
    BagError
        If the bag cannot be read, has no such topic, or the topic is not a String.
    """
    return [(t, m.data) for t, m in _read_typed(path, topic, STRING)]


class HealthReport(NamedTuple):
    """One node's status in a recorded ``/diagnostics`` message (REP-107 level)."""

    log_time_ns: int
    name: str
    level: int
    message: str
    values: Dict[str, str]


def read_health(path: PathLike) -> List[HealthReport]:
    """Every status of the stack's nodes recorded on ``/diagnostics``, in bag order.

    Raises
    ------
    BagError
        If the bag cannot be read, has no ``/diagnostics`` topic (bags recorded before
        the nodes published their health), or the topic has another type.
    """
    return [HealthReport(t, s.name, int(s.level), s.message,
                         {kv.key: kv.value for kv in s.values})
            for t, m in _read_typed(path, _topics.ROS_DIAGNOSTICS, _topics.DIAGNOSTIC_ARRAY)
            for s in m.status]


def _read_typed(path: PathLike, topic: str, msgtype: str) -> List[Tuple[int, Any]]:
    """``(log_time_ns, message)`` of every message on ``topic``, which must be ``msgtype``."""
    p, reader = _open_reader(path)
    try:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            have = ", ".join(sorted({c.topic for c in reader.connections})) or "none"
            raise BagError(p, f"bag has no topic {topic}; it has: {have}")
        if any(c.msgtype != msgtype for c in conns):
            raise BagError(p, f"topic {topic} is {conns[0].msgtype}, not {msgtype}")
        out = []
        try:
            for i, (_conn, log_time, raw) in enumerate(reader.messages(connections=conns)):
                try:
                    message, _end = _deserialize_tolerant(bytes(raw), msgtype)
                except (ValueError, TypeError) as exc:
                    raise BagError(p, f"{topic} message {i} (log time {log_time} ns): "
                                      f"{exc}") from None
                out.append((int(log_time), message))
        except BagError:
            raise
        except Exception as exc:  # ReaderError, sqlite errors, ... (as read_bag)
            raise BagError(p, f"reading {topic} failed: {exc}") from None
        return out
    finally:
        reader.close()
