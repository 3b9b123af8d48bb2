"""Recovery of bags left unfinished by a killed writer: :func:`recover_bag`."""

from __future__ import annotations

import shutil
import sqlite3
import struct
from pathlib import Path
from typing import Any, Dict, Iterator, List, Mapping, Optional, Tuple

from rosbags.rosbag2 import Reader, Writer
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore

from r2r_control.dataio.bagio.conventions import (
    BagError,
    CUSTOM_KEY_PARAMETERS,
    CUSTOM_KEY_RECOVERED,
    PathLike,
    STRING,
    TOPIC_RUN_PARAMETERS,
    _STORAGE_PLUGINS,
    _U32,
    _deserialize_tolerant,
)
from r2r_control.dataio.bagio.reader import _metadata_yaml, _storage_files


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
                    "SELECT topic_type, encoding, encoded_message_definition "
                    "FROM message_definitions"
                ):
                    defs[typ] = text
            except sqlite3.Error:
                pass
            for tid, name, typ, qos_text in con.execute(
                "SELECT id, name, type, offered_qos_profiles FROM topics ORDER BY id"
            ):
                yield "connection", ((str(f), tid), name, typ, defs.get(typ),
                                     parse_qos(qos_text or ""))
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
    if _readable_already(p):
        return {"recovered": False, "messages": None,
                "reason": "bag is readable, nothing to recover"}
    files = _storage_files(p)
    storage = _storage_of(p, files)
    old_meta = _metadata_yaml(p)
    work_root = p / ".r2r_recover"
    if work_root.exists():
        shutil.rmtree(work_root)
    work = work_root / p.name
    scans: List[_McapScan] = []
    source = _mcap_source(files, scans) if storage == "mcap" else _sqlite_source(files)
    copied = _write_recovered(p, work_root, work, storage, source, old_meta, files, scans)
    try:
        new_files = _swap_in_recovered(p, files, work, keep_original)
    except OSError as exc:
        raise BagError(p, _no_room_to_recover(exc)) from None
    finally:
        shutil.rmtree(work_root, ignore_errors=True)
    return {
        "recovered": True,
        "storage": storage,
        "messages": copied.total,
        "topics": copied.counts,
        "chunks_ok": sum(s.chunks_ok for s in scans),
        "chunks_bad": sum(s.chunks_bad for s in scans),
        "torn_bytes": sum(s.torn_tail for s in scans),
        "orphans": copied.orphans,
        "errors": copied.errors,
        "files": sorted(new_files),
    }


def _readable_already(p: Path) -> bool:
    """The bag has a metadata.yaml and every message reads: nothing to recover."""
    if not (p / "metadata.yaml").is_file():
        return False
    try:
        with Reader(p) as reader:
            for _ in reader.messages():
                pass
        return True
    except Exception:  # noqa: BLE001 - the bag is damaged (any error of rosbags): recover it
        return False


def _storage_of(p: Path, files: List[Path]) -> str:
    """``"mcap"`` or ``"sqlite3"``, from the storage files' suffix."""
    if not files:
        raise BagError(p, "nothing to recover: no .mcap or .db3 file")
    suffixes = {f.suffix for f in files}
    if len(suffixes) > 1:
        raise BagError(p, "both .mcap and .db3 files present; cannot tell which is the bag")
    return "mcap" if suffixes == {".mcap"} else "sqlite3"


class _Copied:
    """The records copied into the recovered bag: connections, counts, what was lost."""

    def __init__(self, writer: Writer) -> None:
        self.writer = writer
        self.typestore = get_typestore(Stores.ROS2_JAZZY)  # private: unknown types registered
        self.conns: Dict[Any, Any] = {}
        self.topic_of: Dict[Any, str] = {}
        self.counts: Dict[str, int] = {}
        self.orphans = 0
        self.errors: List[str] = []
        self.params_text: Optional[str] = None

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def add(self, kind: str, item: Any) -> None:
        """One record of :func:`_mcap_source` / :func:`_sqlite_source`."""
        if kind == "connection":
            self._connection(*item)
        elif kind == "message":
            self._message(*item)
        elif kind == "error":
            self.errors.append(item)
        else:
            self.orphans += 1

    def _connection(self, key: Any, topic: str, msgtype: str, msgdef: str, qos: Any) -> None:
        ts = self.typestore
        if msgtype not in ts.types and msgdef:
            try:
                from rosbags.typesys import get_types_from_msg

                ts.register(get_types_from_msg(msgdef, msgtype))
            except Exception:  # noqa: BLE001 - an unparsable definition: copied as bytes
                pass
        if msgtype in ts.types:
            conn = self.writer.add_connection(topic, msgtype, typestore=ts,
                                              offered_qos_profiles=qos)
        else:
            conn = self.writer.add_connection(topic, msgtype, msgdef=msgdef or "",
                                              rihs01="RIHS01_" + "0" * 64,
                                              offered_qos_profiles=qos)
        self.conns[key] = conn
        self.topic_of[key] = topic
        self.counts.setdefault(topic, 0)

    def _message(self, key: Any, stamp: int, data: bytes) -> None:
        self.writer.write(self.conns[key], stamp, data)
        topic = self.topic_of[key]
        self.counts[topic] += 1
        if topic == TOPIC_RUN_PARAMETERS and self.params_text is None:
            try:
                self.params_text = _deserialize_tolerant(data, STRING)[0].data
            except ValueError:
                pass


def _write_recovered(p: Path, work_root: Path, work: Path, storage: str, source,
                     old_meta: Mapping[str, Any], files: List[Path],
                     scans: List[_McapScan]) -> _Copied:
    """Copy every readable record of ``source`` into a new bag at ``work`` and close it;
    on any error (also KeyboardInterrupt) nothing half-written is left."""
    writer = Writer(work, version=Writer.VERSION_LATEST,
                    storage_plugin=_STORAGE_PLUGINS[storage])
    try:
        writer.open()
    except OSError as exc:
        shutil.rmtree(work_root, ignore_errors=True)
        raise BagError(p, _no_room_to_recover(exc)) from None
    try:
        copied = _Copied(writer)
        for kind, item in source:
            copied.add(kind, item)
        if copied.total == 0:
            raise BagError(p, f"nothing to recover in {', '.join(f.name for f in files)}: "
                              f"{_nothing_written(storage)}")
        _write_custom_data(writer, old_meta, copied, files, scans)
        writer.close()
        return copied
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


def _nothing_written(storage: str) -> str:
    if storage == "mcap":
        return ("no complete chunk with messages (the writer was killed before its first "
                "chunk was written)")
    return "no committed message (the writer was killed before its first commit)"


def _write_custom_data(writer: Writer, old_meta: Mapping[str, Any], copied: _Copied,
                       files: List[Path], scans: List[_McapScan]) -> None:
    """The old metadata's custom data, the run parameters again, and the recovery note."""
    for k, v in (old_meta.get("custom_data") or {}).items():
        writer.set_custom_data(str(k), str(v))
    if copied.params_text is not None:
        writer.set_custom_data(CUSTOM_KEY_PARAMETERS, copied.params_text)
    note = f"recover_bag: {copied.total} messages from {', '.join(f.name for f in files)}"
    if scans:
        note += (f"; {sum(s.chunks_ok for s in scans)} chunks read, "
                 f"{sum(s.chunks_bad for s in scans)} damaged, "
                 f"{sum(s.torn_tail for s in scans)} torn bytes at the end")
    writer.set_custom_data(CUSTOM_KEY_RECOVERED, note)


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
