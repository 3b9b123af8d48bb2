"""Tests of r2r_control.dataio.bagio: rosbag2 writing/reading with rosbags (no ROS needed).

Only the tests marked as such import rclpy (and skip without it).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from r2r_control.dataio import bagio
from r2r_control.dataio.bagio import (
    COMMAND_NAMES,
    MEASUREMENT_NAMES,
    QOS_CONTROL,
    QOS_LATCHED,
    BagError,
    BagWriter,
    read_bag,
    read_run_parameters,
    recover_bag,
)
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore

STORAGES = ("mcap", "sqlite3")
EST_LABELS = ("d_T_hat", "d_u_hat", "d_r_hat", "a", "quite_a_long_label_with_odd_length")
TS = get_typestore(Stores.ROS2_JAZZY)
PACKAGE_SRC = Path(__file__).resolve().parent.parent / "src" / "r2r_control"


def _storage_file(bag: Path) -> Path:
    (f,) = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    return f


def _measurement_values(k: int):
    return (
        (0.1 * k, -0.2 * k, 1e-3 * k + 1e-12),
        (10.0 + k, 11.0 - k, 2.0 + 1e-9 * k),
        (0.5 * k, -0.25 * k, 40.0 + math.sin(k)),
    )


def _write_run(path: Path, storage: str, n: int = 300, **kwargs) -> None:
    with BagWriter(path, storage=storage, **kwargs) as w:
        for k in range(n):
            t = 1_000_000 * k + 7  # odd ns: checks exact integer stamps
            w.write_clock(t)
            pos, vel, eff = _measurement_values(k)
            w.write_joint_state("/r2r/measurement", t, MEASUREMENT_NAMES, pos, vel, eff)
            w.write_joint_state("/r2r/command", t, COMMAND_NAMES, effort=(k, -k), timestamp_ns=t + 500)
            w.write_joint_state(
                "/r2r/disturbance_estimate", t, EST_LABELS, effort=np.arange(len(EST_LABELS)) + k
            )


# --------------------------------------------------------------------------------------
# Round trip
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("storage", STORAGES)
def test_joint_state_round_trip(tmp_path, storage):
    bag = tmp_path / "run"
    n = 300
    _write_run(bag, storage, n)
    assert _storage_file(bag).suffix == {"mcap": ".mcap", "sqlite3": ".db3"}[storage]
    data = read_bag(bag)
    assert list(data) == ["/clock", "/r2r/command", "/r2r/disturbance_estimate", "/r2r/measurement"]

    stamps = 1_000_000 * np.arange(n) + 7
    m = data["/r2r/measurement"]
    assert m.msgtype == "sensor_msgs/msg/JointState"
    assert m.names == MEASUREMENT_NAMES
    assert len(m) == n
    np.testing.assert_array_equal(m.stamp_ns, stamps)
    np.testing.assert_array_equal(m.log_time_ns, stamps)
    np.testing.assert_allclose(m.stamp, stamps / 1e9, rtol=0, atol=1e-15)
    expected = [_measurement_values(k) for k in range(n)]
    np.testing.assert_array_equal(m.position, [e[0] for e in expected])  # bit exact
    np.testing.assert_array_equal(m.velocity, [e[1] for e in expected])
    np.testing.assert_array_equal(m.effort, [e[2] for e in expected])
    np.testing.assert_array_equal(m.signal("web", "effort"), [e[2][2] for e in expected])
    np.testing.assert_array_equal(m.signal("unwinder", "position"), [e[0][0] for e in expected])

    c = data["/r2r/command"]
    assert c.names == COMMAND_NAMES
    assert c.position.shape == (n, 0) and c.velocity.shape == (n, 0)
    np.testing.assert_array_equal(c.effort, np.c_[np.arange(n), -np.arange(n)])
    np.testing.assert_array_equal(c.log_time_ns, stamps + 500)
    np.testing.assert_array_equal(c.stamp_ns, stamps)

    d = data["/r2r/disturbance_estimate"]
    assert d.names == EST_LABELS
    np.testing.assert_array_equal(d.effort, np.arange(len(EST_LABELS))[None, :] + np.arange(n)[:, None])

    clk = data["/clock"]
    assert clk.msgtype == "rosgraph_msgs/msg/Clock" and clk.names == ()
    np.testing.assert_array_equal(clk.stamp_ns, stamps)
    assert clk.effort.shape == (n, 0)

    # A subset, in the requested order.
    sub = read_bag(bag, ["/r2r/measurement", "/clock"])
    assert list(sub) == ["/r2r/measurement", "/clock"]


@pytest.mark.parametrize("storage", STORAGES)
def test_bytes_equal_rosbags_serializer(tmp_path, storage):
    """write_joint_state packs into a template; the bytes must be rosbags' own."""
    bag = tmp_path / "b"
    cases = [
        (MEASUREMENT_NAMES, (1.0, 2.0, 3.0), (4.0, 5.0, 6.0), (7.0, 8.0, 9.0)),
        (COMMAND_NAMES, (), (), (1.5, -2.5)),
        (("x",), (1.0,), (), ()),
        ((), (), (), ()),
        (EST_LABELS, (), (), tuple(range(5))),
    ]
    with BagWriter(bag, storage=storage) as w:
        for i, (names, p, v, e) in enumerate(cases):
            for k in range(3):  # first one via rosbags, the others via the template
                w.write_joint_state(f"/t{i}", 123_456_789_012 + k, names, p, v, e)
    with Reader(bag) as reader:
        for conn, _, raw in reader.messages():
            msg = TS.deserialize_cdr(raw, conn.msgtype)  # strict rosbags decoding
            ref = TS.serialize_cdr(msg, conn.msgtype, little_endian=True)
            assert bytes(raw) == bytes(ref)


def test_rosbags_reader_sees_types_counts_qos(tmp_path):
    bag = tmp_path / "q"
    _write_run(bag, "mcap", 50, run_parameters={"loop.rate_hz": 1000.0})
    with Reader(bag) as reader:
        topics = reader.topics
        assert {t: i.msgtype for t, i in topics.items()} == {
            "/clock": "rosgraph_msgs/msg/Clock",
            "/r2r/measurement": "sensor_msgs/msg/JointState",
            "/r2r/command": "sensor_msgs/msg/JointState",
            "/r2r/disturbance_estimate": "sensor_msgs/msg/JointState",
            "/r2r/run_parameters": "std_msgs/msg/String",
        }
        assert {t: i.msgcount for t, i in topics.items()} == {
            "/clock": 50,
            "/r2r/measurement": 50,
            "/r2r/command": 50,
            "/r2r/disturbance_estimate": 50,
            "/r2r/run_parameters": 1,
        }
        for t, info in topics.items():
            (conn,) = info.connections
            want = QOS_LATCHED if t == "/r2r/run_parameters" else QOS_CONTROL
            assert conn.ext.offered_qos_profiles == [want]
        assert reader.message_count == 201
    # The metadata is rosbag2 version 9 with Jazzy's string enums.
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    qos = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
        for t in meta["topics_with_message_count"]
    }
    assert qos["/r2r/run_parameters"] == [
        {
            "history": "keep_last",
            "depth": 1,
            "reliability": "reliable",
            "durability": "transient_local",
            "deadline": {"sec": 9223372036, "nsec": 854775807},
            "lifespan": {"sec": 9223372036, "nsec": 854775807},
            "liveliness": "automatic",
            "liveliness_lease_duration": {"sec": 9223372036, "nsec": 854775807},
            "avoid_ros_namespace_conventions": False,
        }
    ]
    assert qos["/r2r/measurement"][0]["durability"] == "volatile"
    assert qos["/r2r/measurement"][0]["depth"] == 10000
    summary = bagio.bag_summary(bag)
    assert summary["topics"]["/r2r/run_parameters"]["qos"][0]["durability"] == "transient_local"
    assert summary["message_count"] == 201 and summary["storage"] == "mcap"
    assert summary["duration_s"] == pytest.approx((49e6 + 500) / 1e9)  # command log time +500 ns


def test_reads_jazzy_style_bag(tmp_path):
    """A bag laid out like one of ``ros2 bag record`` on Jazzy: file <bag>_0.mcap,
    discovered QoS (history unknown, depth 0), ros_distro jazzy, and messages with
    the trailing bytes rclpy's serializer leaves (read tolerantly)."""
    rclpy_ser = pytest.importorskip("rclpy.serialization")
    sensor_msgs = pytest.importorskip("sensor_msgs.msg")
    inf = QosTime(9223372036, 854775807)
    discovered = Qos(
        QosHistory.UNKNOWN, 0, QosReliability.RELIABLE, QosDurability.VOLATILE, inf, inf,
        QosLiveliness.AUTOMATIC, inf, False,
    )
    bag = tmp_path / "rosbag2_2026_01_01-00_00_00"
    n = 20
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/r2r/command", "sensor_msgs/msg/JointState", typestore=TS,
                                offered_qos_profiles=[discovered])
        for k in range(n):
            msg = sensor_msgs.JointState(name=list(COMMAND_NAMES), effort=[float(k), -float(k)])
            msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000, k
            w.write(conn, 1_700_000_000_000_000_000 + k, bytes(rclpy_ser.serialize_message(msg)))
    (bag / f"{bag.name}.mcap").rename(bag / f"{bag.name}_0.mcap")
    meta_path = bag / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    info = meta["rosbag2_bagfile_information"]
    info["relative_file_paths"] = [f"{bag.name}_0.mcap"]
    info["files"][0]["path"] = f"{bag.name}_0.mcap"
    info["ros_distro"] = "jazzy"
    info["custom_data"] = None
    qos = info["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"][0]
    assert qos["history"] == "unknown" and qos["depth"] == 0
    meta_path.write_text(yaml.safe_dump(meta))
    data = read_bag(bag)
    c = data["/r2r/command"]
    np.testing.assert_array_equal(c.effort, np.c_[np.arange(n), -np.arange(n)])
    np.testing.assert_array_equal(c.stamp_ns, 1_700_000_000_000_000_000 + np.arange(n))
    assert bagio.bag_summary(bag)["ros_distro"] == "jazzy"


# --------------------------------------------------------------------------------------
# rclpy interoperability
# --------------------------------------------------------------------------------------
def test_write_raw_rclpy_bytes(tmp_path):
    rclpy_ser = pytest.importorskip("rclpy.serialization")
    sensor_msgs = pytest.importorskip("sensor_msgs.msg")
    JointState = sensor_msgs.JointState

    def js(names, stamp_ns, position=(), velocity=(), effort=()):
        m = JointState(name=list(names), position=list(position), velocity=list(velocity), effort=list(effort))
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        return m

    n = 40
    meas = [js(MEASUREMENT_NAMES, 5_000_000_000 + 1000 * k, *_measurement_values(k)) for k in range(n)]
    cmd = [js(COMMAND_NAMES, 5_000_000_000 + 1000 * k, effort=(k + 0.5, -k)) for k in range(n)]
    bag = tmp_path / "raw"
    with BagWriter(bag) as w:
        w.add_topic("/r2r/measurement", "sensor_msgs/msg/JointState")
        w.add_topic("/r2r/command", "sensor_msgs/msg/JointState")
        for k in range(n):
            w.write_raw("/r2r/measurement", 9_000 + k, rclpy_ser.serialize_message(meas[k]))
            w.write_raw("/r2r/command", 9_000 + k, rclpy_ser.serialize_message(cmd[k]))
    data = read_bag(bag)
    m, c = data["/r2r/measurement"], data["/r2r/command"]
    assert m.names == MEASUREMENT_NAMES and c.names == COMMAND_NAMES
    np.testing.assert_array_equal(m.position, [list(x.position) for x in meas])
    np.testing.assert_array_equal(m.velocity, [list(x.velocity) for x in meas])
    np.testing.assert_array_equal(m.effort, [list(x.effort) for x in meas])
    np.testing.assert_array_equal(c.effort, [list(x.effort) for x in cmd])
    assert c.position.shape == (n, 0)
    np.testing.assert_array_equal(m.stamp_ns, 5_000_000_000 + 1000 * np.arange(n))
    np.testing.assert_array_equal(m.log_time_ns, 9_000 + np.arange(n))

    # The stored bytes decode with stock rosbags (strict) and with rclpy.
    with Reader(bag) as reader:
        for conn, _, raw in reader.messages():
            TS.deserialize_cdr(raw, conn.msgtype)
            back = rclpy_ser.deserialize_message(raw, JointState)
            assert list(back.name) in (list(MEASUREMENT_NAMES), list(COMMAND_NAMES))


def test_rclpy_reads_rosbags_bytes(tmp_path):
    """Bytes of write_joint_state deserialize in rclpy to the same values."""
    rclpy_ser = pytest.importorskip("rclpy.serialization")
    sensor_msgs = pytest.importorskip("sensor_msgs.msg")
    bag = tmp_path / "r"
    _write_run(bag, "mcap", 5)
    seen = set()
    with Reader(bag) as reader:
        for conn, _, raw in reader.messages():
            if conn.msgtype != "sensor_msgs/msg/JointState":
                continue
            ours = TS.deserialize_cdr(raw, conn.msgtype)
            theirs = rclpy_ser.deserialize_message(raw, sensor_msgs.JointState)
            assert list(theirs.name) == list(ours.name)
            assert (theirs.header.stamp.sec, theirs.header.stamp.nanosec) == (
                ours.header.stamp.sec, ours.header.stamp.nanosec)
            for f in ("position", "velocity", "effort"):
                np.testing.assert_array_equal(np.asarray(getattr(theirs, f)), getattr(ours, f))
            seen.add(conn.topic)
    assert seen == {"/r2r/measurement", "/r2r/command", "/r2r/disturbance_estimate"}


def test_empty_effort(tmp_path):
    """Documents the empty-float64-array trap.

    rclpy's serialize_message (Fast DDS) returns its size *estimate*, so a JointState
    with an empty float64 sequence (empty effort, and also the empty position/velocity
    of /r2r/command) ends with 4-12 bytes of garbage, which stock rosbags refuses.
    write_raw drops those bytes; write_joint_state never produces them.
    """
    bag = tmp_path / "e"
    with BagWriter(bag) as w:
        w.write_joint_state("/r2r/odd", 1, ("a", "b"), position=(1.0, 2.0), velocity=(3.0, 4.0))
        w.write_joint_state("/r2r/odd", 2, ("a", "b"), position=(5.0, 6.0), velocity=(7.0, 8.0))
    d = read_bag(bag)["/r2r/odd"]
    assert d.effort.shape == (2, 0)
    np.testing.assert_array_equal(d.position, [[1, 2], [5, 6]])
    with Reader(bag) as reader:
        for conn, _, raw in reader.messages():
            TS.deserialize_cdr(raw, conn.msgtype)  # strict decoding works
    with pytest.raises(ValueError, match="effort has 1 values for 2 names"):
        with BagWriter(tmp_path / "bad") as w:
            w.write_joint_state("/r2r/odd", 1, ("a", "b"), effort=(1.0,))

    rclpy_ser = pytest.importorskip("rclpy.serialization")
    sensor_msgs = pytest.importorskip("sensor_msgs.msg")
    msg = sensor_msgs.JointState(name=["a", "b"], position=[1.0, 2.0], velocity=[3.0, 4.0])
    raw = bytes(rclpy_ser.serialize_message(msg))
    if len(raw) > len(TS.serialize_cdr(TS.deserialize_cdr(raw[:88], "sensor_msgs/msg/JointState"),
                                       "sensor_msgs/msg/JointState", little_endian=True)):
        # The trap is present with this RMW: stock rosbags cannot decode the bytes.
        with pytest.raises(SerdeError, match="size mismatch"):
            TS.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
    bag2 = tmp_path / "e2"
    with BagWriter(bag2) as w:
        w.add_topic("/r2r/odd", "sensor_msgs/msg/JointState")
        w.write_raw("/r2r/odd", 5, raw)
        # Bytes that are not a JointState are refused, nothing unreadable is written.
        with pytest.raises(BagError, match="do not decode as sensor_msgs/msg/JointState"):
            w.write_raw("/r2r/odd", 6, raw[:30])
        with pytest.raises(BagError, match="was not added"):
            w.write_raw("/r2r/other", 6, raw)
    with Reader(bag2) as reader:
        ((conn, _, stored),) = list(reader.messages())
        back = TS.deserialize_cdr(stored, conn.msgtype)
        assert list(back.position) == [1.0, 2.0] and len(back.effort) == 0
        assert rclpy_ser.deserialize_message(stored, sensor_msgs.JointState).velocity.tolist() == [3.0, 4.0]
    assert read_bag(bag2)["/r2r/odd"].position.tolist() == [[1.0, 2.0]]


# --------------------------------------------------------------------------------------
# Run parameters
# --------------------------------------------------------------------------------------
PARAMS = {
    "web.thickness": 5.0e-5,
    "web.young_modulus": 4.0e9,
    "loop.rate_hz": 1000.0,
    "tension.setpoint": 0.1,
    "third": 1.0 / 3.0,
    "big": 1.0e300,
    "neg_zero": -0.0,
    "steps": 600000,
    "negative": -3,
    "observer.enabled": True,
    "noise.enabled": False,
    "controller.switching": "sat",
    "looks_like_bool": "yes",
    "looks_like_float": "1e3",
    "empty": "",
    "setpoint.times": [0.0, 2.5, 1e-3],
    "setpoint.values": [],
}


@pytest.mark.parametrize("storage", STORAGES)
def test_run_parameters_round_trip(tmp_path, storage):
    bag = tmp_path / "p"
    params = dict(PARAMS, numpy_float=np.float64(0.7), numpy_list=np.array([1.5, 2.5]))
    _write_run(bag, storage, 3, run_parameters=params, description="paper scenario, run 1")
    back = read_run_parameters(bag)
    expected = dict(PARAMS, numpy_float=0.7, numpy_list=[1.5, 2.5])
    assert back == expected
    assert [type(back[k]) for k in expected] == [type(v) for v in expected.values()]
    assert math.copysign(1.0, back["neg_zero"]) == -1.0
    # The latched message comes first, with the first message's log time.
    with Reader(bag) as reader:
        first = next(iter(reader.messages()))
        assert first[0].topic == "/r2r/run_parameters" and first[1] == 7
    summary = bagio.bag_summary(bag)
    assert summary["parameters"] == expected
    assert summary["description"] == "paper scenario, run 1"
    custom = summary["custom_data"]
    assert yaml.safe_load(custom["r2r.run_parameters"]) == expected


def test_run_parameters_from_custom_data_only(tmp_path):
    bag = tmp_path / "c"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        w.set_custom_data("r2r.run_parameters", yaml.safe_dump({"a": 1.5}))
        conn = w.add_connection("/clock", "rosgraph_msgs/msg/Clock", typestore=TS)
        w.write(conn, 1, b"\x00\x01\x00\x00" + bytes(8))
    assert read_run_parameters(bag) == {"a": 1.5}


def test_run_parameters_missing_and_invalid(tmp_path):
    bag = tmp_path / "n"
    _write_run(bag, "mcap", 2)
    with pytest.raises(BagError, match="no run parameters"):
        read_run_parameters(bag)
    assert bagio.bag_summary(bag)["parameters"] is None
    with pytest.raises(TypeError, match="'nested'"):
        BagWriter(tmp_path / "x", run_parameters={"nested": {"a": 1}})
    assert not (tmp_path / "x").exists()


# --------------------------------------------------------------------------------------
# Writer behaviour
# --------------------------------------------------------------------------------------
def test_existing_path_refused_and_untouched(tmp_path):
    bag = tmp_path / "exists"
    bag.mkdir()
    (bag / "keep.txt").write_text("precious")
    before = sorted((p.name, p.stat().st_mtime_ns, p.stat().st_size) for p in bag.iterdir())
    with pytest.raises(FileExistsError, match=str(bag)):
        BagWriter(bag, run_parameters={"a": 1})
    assert sorted((p.name, p.stat().st_mtime_ns, p.stat().st_size) for p in bag.iterdir()) == before
    f = tmp_path / "afile"
    f.write_text("x")
    with pytest.raises(FileExistsError, match="afile"):
        BagWriter(f, storage="sqlite3")
    assert f.read_text() == "x"


def test_close_idempotent_and_exception_keeps_data(tmp_path):
    bag = tmp_path / "x"
    w = BagWriter(bag)
    w.write_clock(5)
    w.close()
    w.close()
    assert w.closed
    with pytest.raises(BagError, match="closed"):
        w.write_clock(6)
    assert len(read_bag(bag)["/clock"]) == 1

    bag2 = tmp_path / "y"
    with pytest.raises(RuntimeError, match="boom"):
        with BagWriter(bag2) as w:
            w.write_joint_state("/r2r/command", 1, COMMAND_NAMES, effort=(1.0, 2.0))
            raise RuntimeError("boom")
    assert read_bag(bag2)["/r2r/command"].effort.tolist() == [[1.0, 2.0]]


def test_writer_refuses_wrong_types_and_arguments(tmp_path):
    with BagWriter(tmp_path / "w") as w:
        with pytest.raises(ValueError, match="carries sensor_msgs/msg/JointState"):
            w.add_topic("/r2r/measurement", "std_msgs/msg/String")
        with pytest.raises(ValueError, match="unknown to the rosbags"):
            w.add_topic("/foo", "no_pkg/msg/Nothing")
        w.add_topic("/r2r/status", "std_msgs/msg/String", latched=True)
        w.add_topic("/r2r/status", "std_msgs/msg/String", latched=True)  # same again: fine
        with pytest.raises(ValueError, match="was added as std_msgs/msg/String"):
            w.write_joint_state("/r2r/status", 0, ("a",), effort=(1.0,))
        with pytest.raises(ValueError, match="int32 seconds"):
            w.write_clock(2**31 * 1_000_000_000)
    with pytest.raises(ValueError, match="unknown storage"):
        BagWriter(tmp_path / "z", storage="rosbag1")
    assert not (tmp_path / "z").exists()


# --------------------------------------------------------------------------------------
# Reader errors
# --------------------------------------------------------------------------------------
def test_missing_topic_error_lists_available(tmp_path):
    bag = tmp_path / "m"
    _write_run(bag, "mcap", 2)
    with pytest.raises(BagError) as info:
        read_bag(bag, ["/r2r/measurement", "/r2r/truth"])
    text = str(info.value)
    assert "has no topic /r2r/truth" in text and str(bag) in text
    for topic in ("/clock", "/r2r/command", "/r2r/disturbance_estimate", "/r2r/measurement"):
        assert topic in text.split("it has:")[1]
    assert info.value.path == str(bag)


def test_missing_path_and_not_a_bag(tmp_path):
    with pytest.raises(BagError, match="no such file"):
        read_bag(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="not a rosbag2 bag"):
        read_bag(tmp_path / "empty")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(BagError, match="not a rosbag2 bag"):
        read_bag(tmp_path / "notes.txt")
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "metadata.yaml").write_text("just: [a, list")
    with pytest.raises(BagError, match="cannot be opened by rosbags"):
        read_bag(junk)


def test_foreign_message_type(tmp_path):
    bag = tmp_path / "f"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/r2r/measurement", "std_msgs/msg/String", typestore=TS)
        w.write(conn, 1, bytes(TS.serialize_cdr(TS.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String")))
    with pytest.raises(BagError, match="topic /r2r/measurement has type std_msgs/msg/String.*JointState"):
        read_bag(bag)
    with pytest.raises(BagError, match="has type std_msgs/msg/String"):
        read_bag(bag, ["/r2r/measurement"])
    with BagWriter(tmp_path / "g", run_parameters={"a": 1}) as w:
        w.write_clock(1)
    with pytest.raises(BagError, match="read_bag cannot decode.*read_run_parameters"):
        read_bag(tmp_path / "g", ["/r2r/run_parameters"])


def test_names_must_not_change(tmp_path):
    bag = tmp_path / "n"
    with BagWriter(bag) as w:
        w.write_joint_state("/r2r/truth", 1, ("a", "b"), effort=(1.0, 2.0))
        w.write_joint_state("/r2r/truth", 2, ("a", "b"), effort=(1.0, 2.0))
        w.write_joint_state("/r2r/truth", 3, ("a", "c"), effort=(1.0, 2.0))
    with pytest.raises(BagError, match=r"message 2 has names \['a', 'c'\] but the first message had \['a', 'b'\]"):
        read_bag(bag)


def test_signal_errors(tmp_path):
    bag = tmp_path / "s"
    _write_run(bag, "mcap", 2)
    c = read_bag(bag, ["/r2r/command"])["/r2r/command"]
    with pytest.raises(KeyError, match="no signal 'tension'; it has: unwinder, rewinder"):
        c.signal("tension")
    with pytest.raises(ValueError, match="no position values"):
        c.signal("unwinder", "position")


# --------------------------------------------------------------------------------------
# Unfinished / truncated bags and recovery
# --------------------------------------------------------------------------------------
def _big_run(bag: Path, storage: str = "mcap", n: int = 20000) -> None:
    # ~4 MB of measurement messages: several 1 MiB MCAP chunks.
    with BagWriter(bag, storage=storage, run_parameters={"n": n}, flush_interval_s=None) as w:
        for k in range(n):
            w.write_joint_state("/r2r/measurement", k * 1_000_000, MEASUREMENT_NAMES, *_measurement_values(k))


@pytest.mark.parametrize("storage", STORAGES)
def test_metadata_removed_then_recovered(tmp_path, storage):
    bag = tmp_path / "run"
    _big_run(bag, storage, 3000)
    (bag / "metadata.yaml").unlink()
    with pytest.raises(BagError) as info:
        read_bag(bag)
    text = str(info.value)
    assert "metadata.yaml is missing" in text and "recover_bag" in text
    assert "can be read directly" in text  # the storage file itself was finished
    direct = read_bag(_storage_file(bag))  # ... so it can be read without metadata
    assert len(direct["/r2r/measurement"]) == 3000

    report = recover_bag(bag)
    assert report["recovered"] and report["messages"] == 3001
    assert report["topics"] == {"/r2r/run_parameters": 1, "/r2r/measurement": 3000}
    data = read_bag(bag)["/r2r/measurement"]
    np.testing.assert_array_equal(data.effort, [_measurement_values(k)[2] for k in range(3000)])
    assert read_run_parameters(bag) == {"n": 3000}
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert "r2r.recovered" in meta["custom_data"]
    assert recover_bag(bag)["recovered"] is False  # readable now: nothing to do
    # The original file was kept aside.
    assert any(p.name.endswith(".unfinished") for p in bag.iterdir())


def test_mcap_cut_in_half_then_recovered(tmp_path):
    bag = tmp_path / "cut"
    n = 20000
    _big_run(bag, "mcap", n)
    f = _storage_file(bag)
    size = f.stat().st_size
    with f.open("r+b") as fh:
        fh.truncate(size // 2)
    with pytest.raises(BagError, match="truncated or unfinished.*File end magic is invalid.*recover_bag"):
        read_bag(bag)
    (bag / "metadata.yaml").unlink()
    with pytest.raises(BagError, match="metadata.yaml is missing.*rosbags cannot read.*File end magic"):
        read_bag(bag)
    report = recover_bag(bag, keep_original=False)
    assert report["torn_bytes"] > 0 and report["chunks_ok"] >= 1
    m = read_bag(bag)["/r2r/measurement"]
    got = len(m)
    assert 0 < got < n
    # What survives is exactly the first `got` messages; the loss is the torn chunk.
    np.testing.assert_array_equal(m.position, [_measurement_values(k)[0] for k in range(got)])
    lost_bytes = (n // 2 - got) * size / n
    assert lost_bytes <= 1.1 * 2**20
    assert [p.name for p in bag.iterdir()] == sorted(["cut.mcap", "metadata.yaml"]) or set(
        p.name for p in bag.iterdir()) == {"cut.mcap", "metadata.yaml"}


def test_sqlite_cut_in_half_is_an_error(tmp_path):
    bag = tmp_path / "cut"
    _big_run(bag, "sqlite3", 5000)
    f = _storage_file(bag)
    with f.open("r+b") as fh:
        fh.truncate(f.stat().st_size // 2)
    with pytest.raises(BagError):
        read_bag(bag)


def test_nothing_to_recover(tmp_path):
    bag = tmp_path / "early"
    w = BagWriter(bag, flush_interval_s=None)
    w.write_clock(1)
    # Simulate a kill before the first chunk: only the MCAP header is on disk.
    w._writer.storage.bio.flush()
    with pytest.raises(BagError, match="nothing to recover.*first chunk"):
        recover_bag(bag)
    w.close()


_CHILD = textwrap.dedent(
    """
    import os, struct, sys
    from r2r_control.dataio import bagio
    path, storage, progress = sys.argv[1], sys.argv[2], sys.argv[3]
    fd = os.open(progress, os.O_RDWR | os.O_CREAT)
    labels = ("a", "b", "c", "d", "e")
    w = bagio.BagWriter(path, storage=storage, run_parameters={"loop.rate_hz": 1000.0})
    k = 0
    while True:
        t = k * 1_000_000
        w.write_clock(t)
        w.write_joint_state("/r2r/measurement", t, bagio.MEASUREMENT_NAMES, (k, 1, 2), (3, 4, 5), (6, 7, 8))
        w.write_joint_state("/r2r/command", t, bagio.COMMAND_NAMES, effort=(k, -k))
        w.write_joint_state("/r2r/disturbance_estimate", t, labels, effort=(k,) * 5)
        k += 1
        os.pwrite(fd, struct.pack("<q", k), 0)  # steps completely written
    """
)


@pytest.mark.parametrize("storage", STORAGES)
def test_sigkill_mid_run_then_recovered(tmp_path, storage):
    bag = tmp_path / "killed"
    progress = tmp_path / "progress"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(PACKAGE_SRC), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(bag), storage, str(progress)], env=env)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            files = list(bag.glob("*.mcap")) + list(bag.glob("*.db3"))
            if files and files[0].stat().st_size > 3 * 2**20:
                time.sleep(0.3)  # kill somewhere inside a chunk, not right after one
                break
            assert proc.poll() is None, "writer died on its own"
            time.sleep(0.05)
        else:
            pytest.fail("writer too slow")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    written = int.from_bytes(progress.read_bytes()[:8], "little")
    with pytest.raises(BagError, match="metadata.yaml is missing"):
        read_bag(bag)
    report = recover_bag(bag)
    assert report["recovered"]
    data = read_bag(bag)
    m = data["/r2r/measurement"]
    got = len(m)
    assert got > 0
    np.testing.assert_array_equal(m.position[:, 0], np.arange(got))  # a gap-free prefix
    np.testing.assert_array_equal(data["/r2r/command"].effort[:, 0], np.arange(len(data["/r2r/command"])))
    assert read_run_parameters(bag) == {"loop.rate_hz": 1000.0}
    with Reader(bag) as reader:
        payload = sum(len(raw) for _, _, raw in reader.messages())
    lost_bytes = (written - got) * payload / got  # message bytes lost
    # Worst case: one pending 1 MiB chunk (MCAP) / one uncommitted 1 MiB batch (sqlite3).
    # The kill may fall between a message and the progress update: got <= written + 1.
    assert -1 <= written - got and lost_bytes <= 1.05 * 2**20, (storage, written, got, lost_bytes)


def test_compressed_mcap_round_trip_and_recovery(tmp_path):
    bag = tmp_path / "z"
    n = 20000
    with BagWriter(bag, compress=True, flush_interval_s=None) as w:
        for k in range(n):
            w.write_joint_state("/r2r/measurement", k * 1_000_000, MEASUREMENT_NAMES, *_measurement_values(k))
    m = read_bag(bag)["/r2r/measurement"]
    np.testing.assert_array_equal(m.velocity, [_measurement_values(k)[1] for k in range(n)])
    f = _storage_file(bag)
    with f.open("r+b") as fh:  # drop the summary and part of the last chunk
        fh.truncate(f.stat().st_size * 3 // 4)
    report = recover_bag(bag)
    got = report["topics"]["/r2r/measurement"]
    assert report["chunks_ok"] >= 1 and 0 < got < n
    m = read_bag(bag)["/r2r/measurement"]
    np.testing.assert_array_equal(m.velocity, [_measurement_values(k)[1] for k in range(got)])
    with pytest.raises(ValueError, match="needs the mcap storage"):
        BagWriter(tmp_path / "s", storage="sqlite3", compress=True)


def test_bagio_does_not_import_rclpy():
    code = "import sys, r2r_control.dataio.bagio; assert 'rclpy' not in sys.modules, 'rclpy imported'"
    env = dict(os.environ, PYTHONPATH=str(PACKAGE_SRC))
    subprocess.run([sys.executable, "-c", code], env=env, check=True)
