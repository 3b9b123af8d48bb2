"""A bag written by the node stack, checked with rosbags' own reader and the metadata.

Uses the 2 s lockstep hgdob run shared with ``test_stack_lockstep.py`` (made once per
pytest process, see ``helpers.stack_common.lockstep_run``).
"""

import os
import pathlib
import re

import pytest
import yaml
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from helpers import stack_common as S

from r2r_control.dataio import bagio, topics

CASE = "hgdob"
DURATION = 2.0


@pytest.fixture
def run(ros_env, tmp_path_factory):
    r = S.lockstep_run(CASE, ros_env, tmp_path_factory, DURATION)
    assert r.result.ok, (r.result.returncodes, S.logs_text(r.result.log_dir))
    return r


@pytest.fixture
def contents(run):
    """Everything rosbags' Reader says about the bag, and every message decoded by it."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    out = {"counts": {}, "log_times": [], "decode_errors": []}
    with Reader(run.bag) as reader:
        out["connections"] = list(reader.connections)
        out["topics"] = dict(reader.topics)
        out["message_count"] = reader.message_count
        out["start"], out["end"], out["duration"] = reader.start_time, reader.end_time, \
            reader.duration
        for conn, log_time, raw in reader.messages():
            out["counts"][conn.topic] = out["counts"].get(conn.topic, 0) + 1
            out["log_times"].append(log_time)
            try:
                ts.deserialize_cdr(raw, conn.msgtype)      # strict: no trailing bytes
            except Exception as exc:  # noqa: BLE001 - collect them all
                out["decode_errors"].append((conn.topic, repr(exc)))
    return out


def _expected_types():
    return {**topics.RECORDED_TOPICS, topics.RUN_PARAMETERS: topics.STRING}


def test_rosbags_reader_types_and_counts(run, contents):
    expected = _expected_types()
    by_topic = {c.topic: c for c in contents["connections"]}
    assert len(by_topic) == len(contents["connections"]), "one connection per topic"
    assert set(by_topic) == set(expected)
    for topic, conn in by_topic.items():
        assert conn.msgtype == expected[topic], topic
        assert conn.digest.startswith("RIHS01_"), (topic, conn.digest)
        assert conn.ext.serialization_format == "cdr"
        # the reader's per-topic count is what the messages really are
        assert conn.msgcount == contents["counts"].get(topic, 0), topic
        assert contents["topics"][topic].msgcount == conn.msgcount
    assert contents["message_count"] == sum(contents["counts"].values())
    assert contents["decode_errors"] == []
    for topic in S.SIGNAL_TOPICS:     # (exactly one per sample: test_stack_lockstep)
        assert contents["counts"][topic] > 0, topic
    assert contents["counts"][topics.RUN_PARAMETERS] == 1
    print(f"[bag] {sum(contents['counts'].values())} messages: {contents['counts']}")


def test_offered_qos_on_every_topic(contents):
    for conn in contents["connections"]:
        profiles = conn.ext.offered_qos_profiles
        assert profiles, f"{conn.topic}: no offered QoS"
        for q in profiles:
            assert q.reliability == QosReliability.RELIABLE, conn.topic
            if conn.topic in topics.LATCHED_TOPICS:
                assert q.durability == QosDurability.TRANSIENT_LOCAL and q.depth == 1, \
                    (conn.topic, q)
            else:
                assert q.durability == QosDurability.VOLATILE, (conn.topic, q)


def test_mcap_storage(run):
    bag = pathlib.Path(run.bag)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    files = meta["relative_file_paths"]
    assert files and all(f.endswith(".mcap") for f in files)
    for f in files:
        data = (bag / f).read_bytes()
        assert data[:8] == b"\x89MCAP0\r\n" and data[-8:] == b"\x89MCAP0\r\n", f
    assert sorted(os.listdir(bag)) == sorted(files + ["metadata.yaml"])
    assert bagio.bag_summary(bag)["storage"] == "mcap"


def test_metadata_complete(run, contents):
    bag = pathlib.Path(run.bag)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9
    first, last = min(contents["log_times"]), max(contents["log_times"])
    # rosbag2's convention: duration = last - first log time
    assert meta["starting_time"]["nanoseconds_since_epoch"] == first == 0
    assert meta["duration"]["nanoseconds"] == last - first == int(DURATION * 1e9)
    per_topic = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert set(per_topic) == set(_expected_types())
    assert meta["message_count"] == sum(t["message_count"] for t in per_topic.values()) \
        == sum(contents["counts"].values())
    for name, t in per_topic.items():
        tm = t["topic_metadata"]
        assert t["message_count"] == contents["counts"].get(name, 0), name
        assert tm["type"] == _expected_types()[name]
        assert tm["serialization_format"] == "cdr"
        assert tm["offered_qos_profiles"], name
        assert tm["type_description_hash"].startswith("RIHS01_"), name
    (f,) = meta["files"]
    assert f["path"] == meta["relative_file_paths"][0]
    assert f["message_count"] == meta["message_count"]
    assert f["duration"] == meta["duration"]
    assert f["starting_time"] == meta["starting_time"]
    assert meta["compression_format"] == "" and meta["compression_mode"] == ""
    assert "r2r.run_parameters" in meta["custom_data"]


def test_run_parameters_equal_merged_yaml(run):
    """``read_run_parameters`` (the /r2r/run_parameters message) equals the merged
    parameter files plus what the launcher set: ``loop.duration`` (our override),
    ``recorder.bag_path`` and a fresh ``loop.run_id`` (r and 11 hex digits, also in the bag's
    metadata)."""
    from r2r_control.core.parameters import load_parameter_files
    stored = bagio.read_run_parameters(run.bag)
    merged = load_parameter_files(run.files)
    merged["loop.duration"] = DURATION
    merged["recorder.bag_path"] = os.path.abspath(run.bag)
    assert re.fullmatch(r"r[0-9a-f]{11}", stored["loop.run_id"]), stored["loop.run_id"]
    assert bagio.bag_summary(run.bag)["custom_data"]["r2r.run_id"] == stored["loop.run_id"]
    merged["loop.run_id"] = stored["loop.run_id"]
    assert set(stored) == set(merged)
    diff = {k: (stored[k], merged[k]) for k in merged if stored[k] != merged[k]
            or type(stored[k]) is not type(merged[k])}
    assert diff == {}
    # the metadata copy is the same parameter set
    custom = yaml.safe_load(bagio.bag_summary(run.bag)["custom_data"]["r2r.run_parameters"])
    assert custom == stored
