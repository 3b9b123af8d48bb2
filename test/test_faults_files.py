"""Fault injection, malformed files: a parameter YAML with a typo, truncated and foreign
bags given to the analysis tools.

(A bag path that exists already -- recorder exit 2, folder untouched -- is
``test_stack_lockstep.py::test_existing_bag_path_refused``.)"""

import os
import sys
from pathlib import Path

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "helpers"))
sys.path.insert(0, os.path.join(HERE, "..", "src", "r2r_control"))

from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from r2r_control.dataio import topics  # noqa: E402
from r2r_control.dataio.run_data import MissingTopic, load_run, write_result_bag  # noqa: E402
from r2r_control.dataio.bagio import BagError, BagWriter, recover_bag  # noqa: E402
from r2r_control.core.parameters import ParameterError, load_parameter_files  # noqa: E402
from r2r_control.core.simulation import simulate  # noqa: E402
from r2r_control.launcher import run_stack  # noqa: E402

from faults_stack import PAPER, NodeProcess, node_env  # noqa: E402

TYPO_YAML = """\
/**:
  ros__parameters:
    web:
      thicknes: 5.0e-5      # typo of thickness
    loop:
      duration: 1.0
"""


@pytest.fixture(scope="module")
def good_run():
    return simulate(loop__duration=0.3)


@pytest.fixture(scope="module")
def long_run():
    return simulate(loop__duration=3.0)     # a bag of several 1 MiB MCAP chunks


# ---------------------------------------------------------------------------------------
# Parameter files
# ---------------------------------------------------------------------------------------

def test_yaml_typo_refused_by_the_loader(tmp_path):
    path = tmp_path / "typo.yaml"
    path.write_text(TYPO_YAML)
    with pytest.raises(ParameterError) as err:
        load_parameter_files(PAPER + [str(path)])
    assert "unknown parameter 'web.thicknes' in section '/**'" in str(err.value)
    assert str(path) in str(err.value)


@pytest.mark.parametrize("text, needle", [
    ("/**:\n  ros__parameters:\n    controler: {k_T2: 120.0}\n",
     "unknown parameter 'controler.k_T2'"),
    ("contoller:\n  ros__parameters:\n    controller: {k_T2: 120.0}\n",
     "section 'contoller' names no node of this stack"),
    ("/**:\n  ros__parameters:\n    web: {thickness: [1, 2}\n", "not valid YAML"),
    ("/**:\n  parameters:\n    web: {thickness: 5.0e-5}\n", "has no ros__parameters mapping"),
    ("/**:\n  ros__parameters:\n    web: {thickness: -5.0e-5}\n",
     "web.thickness = -5e-05: value -5e-05 must be > 0 (allowed: (0, 0.01] m)"),
])
def test_malformed_yaml_refused_by_the_loader(tmp_path, text, needle):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ParameterError) as err:
        load_parameter_files([str(path)])
    assert needle in str(err.value) and str(path) in str(err.value), str(err.value)


def test_run_stack_refuses_a_typo_before_starting_anything(tmp_path):
    """The launcher reads the files first: no node starts, no bag, no log folder."""
    path = tmp_path / "typo.yaml"
    path.write_text("contoller:\n  ros__parameters:\n    controller: {k_T2: 120.0}\n")
    with pytest.raises(ParameterError, match="contoller"):
        run_stack(PAPER + [str(path)], str(tmp_path / "bag"), env=node_env(),
                  log_dir=str(tmp_path / "logs"))
    assert not (tmp_path / "bag").exists() and not (tmp_path / "logs").exists()


def test_yaml_typo_makes_every_node_exit_2(tmp_path):
    path = tmp_path / "typo.yaml"
    path.write_text(TYPO_YAML)
    procs = {}
    for node in ("plant", "observer", "controller", "recorder"):
        over = {"recorder.bag_path": str(tmp_path / "bag")} if node == "recorder" else {}
        procs[node] = NodeProcess(node, node_env(), tmp_path / "logs",
                                  param_files=PAPER + [str(path)], overrides=over)
    try:
        for node, proc in procs.items():
            status = proc.wait(60.0)
            err = proc.stderr()
            assert status == 2, (node, status, proc.log()[-2000:])
            assert "unknown parameter 'web.thicknes'" in err, err
            assert "did you mean 'web.thickness'?" in err, err
        assert not (tmp_path / "bag").exists()
    finally:
        for proc in procs.values():
            proc.stop()


# ---------------------------------------------------------------------------------------
# Truncated and foreign bags
# ---------------------------------------------------------------------------------------

def _storage(bag: Path) -> Path:
    (f,) = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    return f


def _foreign_bag(path: Path, topic_types):
    ts = get_typestore(Stores.ROS2_JAZZY)
    String = ts.types["std_msgs/msg/String"]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for topic, msgtype in topic_types:
            conn = w.add_connection(topic, msgtype, typestore=ts)
            if msgtype == "std_msgs/msg/String":
                w.write(conn, 1000, ts.serialize_cdr(String(data="hello"), msgtype))


def _check(path, exc_type, *needles):
    with pytest.raises(exc_type) as err:
        load_run(str(path))
    text = str(err.value)
    assert text.startswith(f"bag {path}"), text        # names the file
    for needle in needles:
        assert needle in text, text
    print(f"{exc_type.__name__}: {text}")
    return err.value


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_truncated_bag(tmp_path, long_run, storage):
    good_run = long_run
    bag = Path(write_result_bag(good_run, str(tmp_path / "run"), storage=storage))
    f = _storage(bag)
    with f.open("r+b") as fh:
        fh.truncate(f.stat().st_size // 2)
    if storage == "mcap":
        _check(bag, BagError, "truncated or unfinished", f"recover_bag({str(bag)!r})")
        # given the storage file itself, the hint still names the bag folder ...
        _check(f, BagError, "truncated or unfinished", f"recover_bag({str(bag)!r})")
        # ... and following it gives a readable (shorter) run
        report = recover_bag(bag)
        assert report["recovered"] and report["chunks_ok"] >= 1
        assert 0 < len(load_run(str(bag)).t) < len(good_run.t)
    else:
        _check(bag, BagError, "cannot be opened by rosbags")


def test_unfinished_bag_without_metadata(tmp_path, good_run):
    bag = Path(write_result_bag(good_run, str(tmp_path / "run")))
    f = _storage(bag)
    (bag / "metadata.yaml").unlink()
    with f.open("r+b") as fh:
        fh.truncate(f.stat().st_size * 2 // 3)
    _check(bag, BagError, "metadata.yaml is missing", "recover_bag")


def test_bag_of_another_application(tmp_path):
    bag = tmp_path / "chatter"
    _foreign_bag(bag, [("/chatter", "std_msgs/msg/String")])
    err = _check(bag, MissingTopic, "no messages on /r2r/measurement, /r2r/command",
                 "the bag has: /chatter")
    assert isinstance(err, BagError)


def test_bag_with_a_foreign_type_on_a_stack_topic(tmp_path, good_run):
    bag = tmp_path / "foreign"
    _foreign_bag(bag, [(t, "std_msgs/msg/String") for t in
                       (topics.MEASUREMENT, topics.COMMAND, topics.INTERNALS, topics.ESTIMATE,
                        topics.TRUTH)])
    _check(bag, BagError, f"topic {topics.MEASUREMENT} has type std_msgs/msg/String",
           "sensor_msgs/msg/JointState")


def test_bag_with_foreign_labels(tmp_path, good_run):
    bag = tmp_path / "labels"
    with BagWriter(bag) as w:
        for k in range(5):
            t = k * 1_000_000
            w.write_joint_state(topics.MEASUREMENT, t, topics.MEASUREMENT_NAMES, (0, 0, 0),
                                (0, 0, 0), (0, 0, 50))
            w.write_joint_state(topics.COMMAND, t, topics.COMMAND_NAMES, effort=(1, 2))
            w.write_joint_state(topics.ESTIMATE, t, ("a", "b", "c"), effort=(0, 0, 0))
            w.write_joint_state(topics.INTERNALS, t, ("x",), effort=(0,))
            w.write_joint_state(topics.TRUTH, t, ("y",), effort=(0,))
    _check(bag, BagError, f"{topics.ESTIMATE} has labels ['a', 'b', 'c'], expected "
                          "['d_T', 'd_u', 'd_r']")


def test_not_a_bag_at_all(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(os.urandom(4096))
    _check(junk, BagError, "not an MCAP file: it does not start with the MCAP magic")
    folder = tmp_path / "empty"
    folder.mkdir()
    _check(folder, BagError, "not a rosbag2 bag: no metadata.yaml and no .mcap or .db3")
    _check(tmp_path / "missing", BagError, "no such file or directory")
