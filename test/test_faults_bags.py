"""Fault injection, bags: recorders stopped by SIGINT, SIGTERM and SIGKILL mid-run, and a
run longer than the recorder's queue (depth 10000).

One lockstep run of 30 s (30 001 samples, HGDOB) with four recorders:

* ``sigint`` gets SIGINT at sim t = 2 s, ``sigterm`` SIGTERM at 4 s: each bag is closed
  and complete (metadata.yaml, counts in it = messages in the storage file);
* ``sigkill`` gets SIGKILL at 6 s: ``load_run`` on it says what is wrong and how to
  recover it, ``recover_bag`` gives back everything up to the last complete chunk (the
  loss is measured against the plant's progress, seen on ``/clock``), and nothing else in
  the bags folder changes;
* ``full`` records to the end: no message lost, although the run is three times longer
  than its subscription queues.

(A recorder that stalls mid-run is ``test_stack_lockstep.py::
test_recorder_stall_loses_no_sample``.)
"""

import json
import os
import signal
import sys

import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "helpers"))
sys.path.insert(0, os.path.join(HERE, "..", "src", "r2r_control"))

from r2r_control.dataio import topics  # noqa: E402
from r2r_control.dataio.run_data import load_run, write_result_bag  # noqa: E402
from r2r_control.dataio.bagio import (BagError, bag_summary, read_bag, read_strings,  # noqa: E402
                               recover_bag)
from r2r_control.core.simulation import simulate  # noqa: E402

from faults_stack import (HGDOB, RECORDER_LOSS, Watcher, counted_messages,  # noqa: E402
                          metadata_counts, node_env, recorder_loss, start_stack, tree_hash)

DURATION = 30.0
N = int(DURATION * 1000) + 1
PERIOD_NS = 1_000_000
SIGNALS = {"sigint": (2.0, signal.SIGINT), "sigterm": (4.0, signal.SIGTERM),
           "sigkill": (6.0, signal.SIGKILL)}
SIGNAL_TOPICS = (topics.MEASUREMENT, topics.TRUTH, topics.COMMAND, topics.ESTIMATE,
                 topics.INTERNALS)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bags_faults")
    bags = tmp / "bags"
    sibling = write_result_bag(simulate(loop__duration=0.3), str(bags / "sibling"))
    out = {"bags": bags, "sibling": sibling, "hash_sibling": tree_hash(sibling)}
    paths = {name: str(bags / name) for name in ("full", *SIGNALS)}
    w = Watcher()
    w.subscribe(topics.CLOCK, kind="clock")
    stack = start_stack(node_env(), tmp / "logs", param_files=HGDOB,
                        overrides={"loop.duration": DURATION}, recorders=paths)
    out["stack"], out["paths"] = stack, paths

    def samples_published():
        last = w.latest(topics.CLOCK)   # /clock every 10 samples: k = stamp / period
        return last.stamp // PERIOD_NS + 1 if last else 0

    try:
        for name, (at, sig) in SIGNALS.items():
            w.wait_for(lambda: samples_published() > at * 1000, 300.0, f"sim t = {at} s")
            stack[name].signal(sig)
            out[f"{name}_at"] = samples_published()
        stack["sigkill"].wait(10.0)
        out["kill_published"] = samples_published()    # (the plant went on a little)
        for name in ("sigint", "sigterm"):
            stack[name].wait(30.0)
        # the killed bag as the analysis tools see it, before any recovery
        with pytest.raises(BagError) as err:
            load_run(paths["sigkill"])
        out["unrecovered_error"] = str(err.value)
        out["hash_closed"] = {n: tree_hash(paths[n]) for n in ("sigint", "sigterm")}
        out["files_before_recover"] = sorted(os.listdir(paths["sigkill"]))
        out["recover"] = recover_bag(paths["sigkill"])
        out["hash_after"] = {n: tree_hash(paths[n]) for n in ("sigint", "sigterm")}
        out["hash_sibling_after"] = tree_hash(sibling)
        names = ["plant", "observer", "controller", "full"]
        codes = stack.wait(names, 400.0)
        if any(c is None for c in codes.values()):
            pytest.fail(f"the run did not end: {codes}\n{stack.logs()}")
        out["codes"] = {n: stack[n].poll() for n in stack.procs}
        out["hash_sibling_end"] = tree_hash(sibling)
    finally:
        stack.stop()     # (nothing of this run may outlive the fixture's set-up)
        w.close()
    yield out


@pytest.mark.parametrize("name", ["sigint", "sigterm"])
def test_signal_closes_the_bag(run, name):
    assert run["codes"][name] == 0, run["stack"][name].log()[-2000:]
    bag = run["paths"][name]
    assert os.path.isfile(os.path.join(bag, "metadata.yaml"))
    summary = bag_summary(bag)
    assert summary["message_count"] > 0
    meta = metadata_counts(bag)
    assert meta == counted_messages(bag), (meta, counted_messages(bag))
    data = read_bag(bag, SIGNAL_TOPICS)
    m = data[topics.MEASUREMENT].stamp_ns
    # the run up to about the signal: a gap-free prefix (what DDS did not deliver, the
    # recorder fetched from the producers before it closed)
    assert m[0] == 0 and np.all(np.diff(m) > 0) and m[-1] % PERIOD_NS == 0
    gaps = int(m[-1] // PERIOD_NS + 1 - len(m))
    log = run["stack"][name].log()
    bound = "the bound of an interrupted recorder" in log
    if gaps and bound:
        # the repair was cut by the interrupted recorder's time bound (4 s, before ros2
        # launch's SIGTERM): allowed, if the bag says exactly what it lacks
        custom = summary["custom_data"]
        assert custom["r2r.complete"] == "false", custom
        assert json.loads(custom["r2r.missing"])[topics.MEASUREMENT] == gaps, custom
        print(f"NOTE: {name}: the repair of {gaps} samples was cut by the recorder's bound")
    else:
        assert gaps == 0, (f"{name}: {gaps} samples missing inside the bag "
                           f"({RECORDER_LOSS})\n{log[-3000:]}")
    assert 0.5 * run[f"{name}_at"] < len(m) <= N
    assert len(load_run(bag).t) == len(m)
    print(f"{name} at sample ~{run[f'{name}_at']}: bag closed with {len(m)} measurements, "
          f"{summary['message_count']} messages; metadata counts = messages read")


def test_sigkill_then_recover(run):
    assert run["codes"]["sigkill"] == -signal.SIGKILL
    err = run["unrecovered_error"]
    assert err.startswith(f"bag {run['paths']['sigkill']}")
    assert "metadata.yaml is missing" in err and "recover_bag(" in err, err
    assert "metadata.yaml" not in run["files_before_recover"]
    rep = run["recover"]
    assert rep["recovered"] and rep["chunks_ok"] >= 1
    bag = run["paths"]["sigkill"]
    data = read_bag(bag, SIGNAL_TOPICS)
    m = data[topics.MEASUREMENT]
    got = len(m)
    assert m.stamp_ns[0] == 0 and np.all(np.diff(m.stamp_ns) > 0)
    gaps = int(m.stamp_ns[-1] // PERIOD_NS + 1 - got)
    if gaps:
        print(f"NOTE: sigkill: {gaps} samples missing inside the bag ({RECORDER_LOSS})")
    # the samples recovered are the run's samples (those the full recorder has as well)
    full = read_bag(run["paths"]["full"], [topics.MEASUREMENT])[topics.MEASUREMENT]
    common, i, j = np.intersect1d(m.stamp_ns, full.stamp_ns, return_indices=True)
    assert len(common) > 0.9 * got
    np.testing.assert_array_equal(m.effort[i], full.effort[j])
    published = run["sigkill_at"]
    loss = published - got
    print(f"SIGKILL at ~sample {published} (plant's /clock; {run['kill_published']} when the "
          f"process was gone): recovered {got} measurements ({rep['messages']} messages, "
          f"{rep['chunks_ok']} chunks, {rep['torn_bytes']} torn bytes dropped); lost "
          f"{loss} samples = {loss / 1000:.3f} s of the run")
    assert got > 0 and loss >= -10
    # The writer closes a chunk every 1 MiB (~400 samples of this stack) and every second
    # of wall time, so the loss is one chunk plus what the recorder had not yet taken from
    # its queues; the bound only catches "nothing was flushed".
    assert got > 0.5 * published, (got, published)
    summary = bag_summary(bag)
    assert metadata_counts(bag) == counted_messages(bag)
    assert "recover_bag" in summary["custom_data"]["r2r.recovered"]
    assert len(load_run(bag).t) == got


def test_sigkill_leaves_the_rest_of_the_bags_folder_alone(run):
    assert run["hash_sibling_after"] == run["hash_sibling"] == run["hash_sibling_end"]
    assert run["hash_after"] == run["hash_closed"]
    assert sorted(os.listdir(run["bags"])) == ["full", "sibling", "sigint", "sigkill", "sigterm"]


def test_long_run_loses_no_message(run):
    codes = run["codes"]
    assert {n: codes[n] for n in ("plant", "observer", "controller", "full")} == \
        {"plant": 0, "observer": 0, "controller": 0, "full": 0}, run["stack"].logs()
    bag = run["paths"]["full"]
    status = [s for _t, s in read_strings(bag, topics.STATUS)][-1]
    assert '"state": "finished"' in status and f'"samples": {N}' in status, status
    data = read_bag(bag, SIGNAL_TOPICS)
    counts = {t: len(d) for t, d in data.items()}
    lost = {t: N - c for t, c in counts.items() if c != N}
    print(f"{DURATION:g} s lockstep run, {N} samples (recorder queues: 10000): counts in the "
          f"bag {counts}; lost {lost or 'nothing'}")
    assert not lost, f"{lost}: {recorder_loss(run['stack']['full'])}"
    for t, d in data.items():
        np.testing.assert_array_equal(d.stamp_ns, np.arange(N) * PERIOD_NS, err_msg=t)
    meta = metadata_counts(bag)
    assert meta == counted_messages(bag)
    # /clock every 10 samples (a sample the plant re-sent may repeat its tick).  /clock is
    # for tools and is not repaired (README, Topics): on an overloaded machine a few ticks
    # can be missing (seen: 21 of 3001 with two busy loops and a second test suite on 2
    # cores), but every tick in the bag is one of the run's, in order
    clock = np.unique(read_bag(bag, [topics.CLOCK])[topics.CLOCK].stamp_ns)
    ticks = np.arange(0, N, 10) * PERIOD_NS
    assert np.all(np.isin(clock, ticks)) and len(clock) > 0.9 * len(ticks), clock
    print(f"/clock: {len(clock)} of {len(ticks)} ticks in the bag")
