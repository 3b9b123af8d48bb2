"""The node stack in lockstep: complete bags, bit-exact equality with ``simulate()``,
start order, SIGINT, and an existing bag path.

Real node processes (``python -m r2r_control.ros.<node>_node``).  Every 2 s lockstep run
of a scenario is made once per pytest process (``helpers.stack_common.lockstep_run``) and
shared by the tests below and by ``test_stack_bags.py``.
"""

import json
import os
import pathlib
import random
import re
import signal
import sys
import time

import numpy as np
import pytest

from helpers import stack_common as S

from r2r_control.core.health import ERROR, OK, WARN
from r2r_control.dataio import bagio, run_data, topics
from r2r_control.core.plant import PlantConfig
from r2r_control.core.simulation import simulate

DURATION = 2.0
SETTLE = 0.5          # s: tracking is judged after this
GROUPS = ("measurement", "truth", "estimate", "control")


def _period_ns(params):
    return PlantConfig.from_flat(params).period_ns


def _samples(params):
    return int(round(params["loop.duration"] * params["loop.rate_hz"])) + 1


@pytest.fixture
def run(request, ros_env, tmp_path_factory):
    """The cached 2 s lockstep run of the parametrized case."""
    return S.lockstep_run(request.param, ros_env, tmp_path_factory, DURATION)


def _by_case(fn):
    return pytest.mark.parametrize("run", S.CASES, indirect=True)(fn)


# ----------------------------------------------------------------------------------------
# 1. one complete run per scenario
# ----------------------------------------------------------------------------------------

@_by_case
def test_run_ok(run):
    r = run.result
    assert set(r.returncodes) == set(S.NODES)
    assert r.ok and not r.timed_out, (r.returncodes, S.logs_text(r.log_dir))
    assert all(code == 0 for code in r.returncodes.values()), r.returncodes


@_by_case
def test_signal_topics_complete(run):
    n = _samples(run.params)
    assert n == int(DURATION * run.params["loop.rate_hz"]) + 1 == 2001
    data = bagio.read_bag(run.bag)
    summary = bagio.bag_summary(run.bag)
    for topic in S.SIGNAL_TOPICS:
        with S.recorder_context(run.result.log_dir):
            S.assert_stamps_contiguous(data, topic, _period_ns(run.params), n)
        assert summary["topics"][topic]["count"] == n, topic
        # the recorder logs every signal message at its sample stamp
        assert np.array_equal(data[topic].log_time_ns, data[topic].stamp_ns), topic


@_by_case
def test_clock(run):
    """``/clock`` every ``plant.clock_divider`` samples, starting at sample 0: for N
    samples that is ceil(N / divider) = (N - 1) // divider + 1 messages (201 for 2001
    samples and divider 10, not N / divider = 200.1)."""
    n = _samples(run.params)
    divider = run.params["plant.clock_divider"]
    expected = (n - 1) // divider + 1
    assert expected == -(-n // divider)
    data = bagio.read_bag(run.bag, [topics.CLOCK])
    print(f"[clock] {run.case}: {len(data[topics.CLOCK])} /clock messages for {n} samples, "
          f"divider {divider}")
    with S.recorder_context(run.result.log_dir):
        S.assert_stamps_contiguous(data, topics.CLOCK, _period_ns(run.params), expected,
                                   divider)


@_by_case
def test_final_status_finished(run):
    statuses = bagio.read_strings(run.bag, topics.STATUS)
    assert statuses, "no /r2r/status message in the bag"
    last = json.loads(statuses[-1][1])
    n = _samples(run.params)
    assert last["state"] == "finished", last
    assert last["samples"] == n and last["step"] == n - 1, last
    assert last["mode"] == "lockstep" and last["reason"] == ""
    # one controller answered each sample once, nothing was re-sent or refused
    for counter in ("bad_commands", "ignored_commands", "resends"):
        assert last.get(counter, 0) == 0, (counter, last)
    states = [json.loads(s)["state"] for _, s in statuses]
    print(f"[status] {run.case}: {states}")
    # latched, depth 1: only the newest state is sure to arrive ("running" may be skipped)
    S.assert_states_in_order(states)
    assert states[-1] == "finished", states


@_by_case
def test_health_of_a_clean_run(run):
    """/diagnostics, as recorded: every node of a clean lockstep run reports, none is
    ever ERROR or STALE, and the loop's nodes end OK.  Warnings allowed: the torques
    saturate for the first two samples of the paper scenario (held for 1 s of sample
    time, so over by the end of the 2 s run on any machine), and a recorder on a loaded
    machine may fetch samples DDS did not deliver."""
    health = bagio.read_health(run.bag)
    by_node = {}
    for h in health:
        by_node.setdefault(h.name, []).append((h.level, h.message))
    assert set(by_node) >= {"plant", "observer", "controller", "recorder"}, sorted(by_node)
    allowed = {"controller": {"torque saturated at the drive limit"},
               "recorder": {"samples missing: being fetched from their producers"}}
    for node, reports in by_node.items():
        assert all(lvl < ERROR for lvl, _text in reports), (node, reports)
        assert {text for lvl, text in reports if lvl == WARN} <= allowed.get(node, set()), \
            (node, reports)
    for node in ("plant", "observer", "controller"):
        assert by_node[node][-1] == (OK, "OK"), (node, by_node[node][-3:])
    # what report writes into metrics.json for the run
    from r2r_control import report
    summary = report._health(str(run.bag))
    assert set(summary) == set(by_node), summary
    for node, h in summary.items():
        assert h["reports"] == len(by_node[node]) and set(h["raised"]) <= allowed.get(
            node, set()), (node, h)
        assert h["worst"] == ("WARN" if h["raised"] else "OK"), (node, h)
    assert all(summary[n]["last"] == "OK" for n in ("plant", "observer", "controller"))
    print(f"[health] {run.case}: " + ", ".join(
        f"{n} {len(r)} reports, last {r[-1]}" for n, r in sorted(by_node.items())))


@_by_case
def test_equals_simulate(run):
    """The bag equals the in-process simulation of the same merged parameters."""
    bag_run = run_data.load_run(run.bag)
    with S.recorder_context(run.result.log_dir):
        assert bag_run.summary["missing_samples"] == \
            {t: 0 for t in bag_run.summary["missing_samples"]}
    sim = simulate(run.params)
    worst = (0.0, "")
    for group in GROUPS:
        a, b = getattr(bag_run, group), getattr(sim, group)
        assert set(a) == set(b), (group, set(a) ^ set(b))
        for col in b:
            assert a[col].shape == b[col].shape, (group, col, a[col].shape, b[col].shape)
            assert np.all(np.isfinite(a[col])), (group, col)
            diff = float(np.max(np.abs(a[col] - b[col])))
            if diff > worst[0] or not worst[1]:
                worst = (diff, f"{group}.{col}")
            assert diff <= 1e-12, f"{run.case}: {group}.{col} differs by {diff:g}"
    print(f"[lockstep] {run.case}: largest |bag - simulate()| = {worst[0]:g} ({worst[1]})")


def _tension_rms(res, after=SETTLE):
    """RMS of T - T_d after ``after`` s over the samples the bag has (completeness is
    checked by test_signal_topics_complete)."""
    t = res.measurement["t"]
    err = res.measurement["tension"] - res.control["tension_ref"]
    m = (t >= after) & np.isfinite(err)
    assert m.sum() >= 0.9 * (t >= after).sum(), "too few samples to judge tracking"
    return float(np.sqrt(np.mean(err[m] ** 2)))


@_by_case
def test_tracking(run):
    res = run_data.load_run(run.bag)
    ref = res.control["tension_ref"]
    assert np.all(ref[np.isfinite(ref)] == run.params["setpoint.tension.values"][0])
    rms = _tension_rms(res)
    print(f"[tracking] {run.case}: tension RMS after {SETTLE} s = {rms:.3g} N")
    assert rms < 0.02, f"{run.case}: tension RMS {rms:g} N"


def test_hgdob_beats_smc_sat(ros_env, tmp_path_factory):
    """Compensation with the HGDOB cuts the tension error by more than 10x (in process
    the ratio is ~0.01 for these 2 s runs)."""
    rms = {c: _tension_rms(run_data.load_run(
        S.lockstep_run(c, ros_env, tmp_path_factory, DURATION).bag)) for c in ("smc_sat", "hgdob")}
    ratio = rms["hgdob"] / rms["smc_sat"]
    print(f"[tracking] RMS hgdob / smc_sat = {ratio:.3g}")
    assert ratio < 0.1


# ----------------------------------------------------------------------------------------
# 2. start order
# ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("order", [("recorder", "controller", "observer", "plant"),
                                   ("plant", "observer", "controller", "recorder")],
                         ids=["recorder-first", "plant-first"])
def test_any_start_order(order, ros_env, tmp_path):
    """Nodes started one by one, in either order, with random gaps, find each other;
    the run is complete and still bit-exact (fuzzy: the observer also needs the
    controller's surfaces)."""
    files = S.param_files("fuzzy")
    bag = str(tmp_path / "bag")
    rng = random.Random("-".join(order))
    delays = [0.0] + [rng.uniform(0.05, 0.8) for _ in order[1:]]
    print(f"[order] {' -> '.join(order)} with delays {[round(d, 2) for d in delays]} s")
    procs = S.start_nodes(files, bag, {"loop.duration": repr(DURATION)}, ros_env,
                          tmp_path / "logs", order=order, delays=delays)
    try:
        codes = S.wait_all(procs, 90.0)
    finally:
        S.kill_all(procs)
    assert codes == {n: 0 for n in order}, (codes, S.logs_text(tmp_path / "logs"))
    params = S.merged_params(files, **{"loop.duration": DURATION})
    n = _samples(params)
    data = bagio.read_bag(bag)
    for topic in S.SIGNAL_TOPICS:
        with S.recorder_context(tmp_path / "logs"):
            S.assert_stamps_contiguous(data, topic, _period_ns(params), n)
    bag_run, sim = run_data.load_run(bag), simulate(params)
    for group in GROUPS:
        a, b = getattr(bag_run, group), getattr(sim, group)
        for col in b:
            assert float(np.max(np.abs(a[col] - b[col]))) <= 1e-12, (group, col)


#: Repetitions of the recorder stall (R2R_STALL_REPEATS; 20 of 20 measured for the README).
STALL_REPEATS = int(os.environ.get("R2R_STALL_REPEATS", "3"))
STALL_SECONDS = float(os.environ.get("R2R_STALL_SECONDS", "2.0"))


@pytest.mark.parametrize("repeat", range(STALL_REPEATS))
def test_recorder_stall_loses_no_sample(ros_env, tmp_path, repeat):
    """A recorder that stalls for 2 s of wall time mid-run still records every sample
    (the loop goes on meanwhile: even on a loaded machine it makes > 100 samples/s).
    Completeness does not rest on DDS alone: Fast DDS sometimes does not repair one topic
    for the reader that stalled (seen before the repair protocol: 3439 of 4001 estimates
    missing in about 1 run in 15); the recorder sees the gaps by stamp and asks the
    producers, which keep ``loop.history_depth`` samples, to re-send them."""
    files = S.param_files("hgdob")
    bag = str(tmp_path / "bag")
    procs = S.start_nodes(files, bag, {"loop.duration": "4.0"}, ros_env, tmp_path / "logs")
    try:
        S.wait_for_bag_data(bag, procs)
        os.kill(procs["recorder"].pid, signal.SIGSTOP)
        time.sleep(STALL_SECONDS)
        os.kill(procs["recorder"].pid, signal.SIGCONT)
        codes = S.wait_all(procs, 90.0)
    finally:
        if procs["recorder"].poll() is None:
            os.kill(procs["recorder"].pid, signal.SIGCONT)
        S.kill_all(procs)
    assert codes == {n: 0 for n in S.NODES}, (codes, S.logs_text(tmp_path / "logs"))
    params = S.merged_params(files, **{"loop.duration": 4.0})
    data = bagio.read_bag(bag)
    repaired = [line for line in S.logs_text(tmp_path / "logs").splitlines()
                if "asking for" in line or "bag closed" in line]
    print(f"[stall] counts {({t: len(data[t]) for t in S.SIGNAL_TOPICS})} of "
          f"{_samples(params)}; recorder: {repaired}")
    for topic in S.SIGNAL_TOPICS:
        S.assert_stamps_contiguous(data, topic, _period_ns(params), _samples(params))
    custom = bagio.bag_summary(bag)["custom_data"]
    assert custom["r2r.complete"] == "true", custom.get("r2r.incomplete_reason")


# ----------------------------------------------------------------------------------------
# 3. SIGINT
# ----------------------------------------------------------------------------------------

LONG = 60.0   # s of sim time: the run is still going when the SIGINT comes


def _check_interrupted_bag(bag, params):
    """A bag cut short by SIGINT: finished (metadata.yaml), readable, no gap."""
    bag = pathlib.Path(bag)
    assert (bag / "metadata.yaml").is_file(), sorted(os.listdir(bag))
    summary = bagio.bag_summary(bag)
    assert summary["message_count"] > 0
    data = bagio.read_bag(bag)
    counts = {t: len(data[t]) for t in S.SIGNAL_TOPICS}
    n = counts[topics.MEASUREMENT]
    print(f"[sigint] bag {bag.name}: {summary['message_count']} messages, counts {counts}")
    assert 0 < n < _samples(params), counts
    period = _period_ns(params)
    for topic in S.SIGNAL_TOPICS:
        assert summary["topics"][topic]["count"] == counts[topic] > 0, topic
        stamps = data[topic].stamp_ns
        # sample stamps from 0 on, each recorded once (completeness: see the 2 s runs)
        assert stamps[0] == 0 and np.all(stamps % period == 0), topic
        assert np.all(np.diff(stamps) > 0), f"{topic}: duplicate or reordered stamps"
    # the last status: "running", or the plant's final "ended" (reason "interrupted") if
    # it reached the recorder before the bag was closed
    statuses = [json.loads(s) for _, s in bagio.read_strings(bag, topics.STATUS)]
    assert statuses, "no /r2r/status in the bag"
    last = statuses[-1]
    assert last["state"] == "running" or (last["state"] == "ended"
                                          and last["reason"] == "interrupted"), last
    S.assert_states_in_order([st["state"] for st in statuses])
    meta = bagio.reader._metadata_yaml(bag)
    assert meta["message_count"] == summary["message_count"]
    return summary


@pytest.mark.parametrize("inherited", ["default", "ignored"])
def test_sigint_to_every_node(inherited, ros_env, tmp_path):
    """SIGINT to each node process at once mid-run, as ``ros2 launch`` does on Ctrl-C: all
    exit 0 promptly, with no FATAL line and no traceback in any log, and the bag is closed
    with the end of the run in it: the last status is ``ended``, reason ``interrupted``,
    with the plant's step and sample count, and every sample up to it is in the bag.

    ``inherited="ignored"`` starts the nodes with SIGINT at SIG_IGN (as from a
    non-interactive shell's background job): run_node installs its own SIGINT
    handler regardless, so the nodes still stop.
    """
    files = S.param_files("hgdob")
    bag = str(tmp_path / "bag")
    procs = S.start_nodes(files, bag, {"loop.duration": repr(LONG)}, ros_env,
                          tmp_path / "logs", sigint=inherited)
    try:
        S.wait_for_bag_data(bag, procs)
        time.sleep(0.5)
        states = {n: S.sigint_state(p.pid) for n, p in procs.items()}
        print(f"[sigint] inherited {inherited}: SIGINT disposition in the nodes: {states}")
        assert all(s == "caught" for s in states.values()), states
        t0 = time.monotonic()
        for p in procs.values():
            p.send_signal(signal.SIGINT)
        codes = S.wait_all(procs, 15.0)
        print(f"[sigint] exit codes {codes} after {time.monotonic() - t0:.2f} s")
    finally:
        S.kill_all(procs)
    logs = S.logs_text(tmp_path / "logs")
    assert codes == {n: 0 for n in S.NODES}, (codes, logs)
    assert "FATAL" not in logs and "Traceback" not in logs, logs
    params = S.merged_params(files, **{"loop.duration": LONG})
    _check_interrupted_bag(bag, params)
    last = json.loads(bagio.read_strings(bag, topics.STATUS)[-1][1])
    assert last["state"] == "ended" and last["reason"] == "interrupted", last
    data = bagio.read_bag(bag, [topics.MEASUREMENT])
    assert last["samples"] == last["step"] + 1 == len(data[topics.MEASUREMENT]), last
    custom = bagio.bag_summary(bag)["custom_data"]
    assert custom["r2r.complete"] == "true", custom
    print(f"[sigint] final status in the bag: {last['state']} ({last['reason']}) at step "
          f"{last['step']}, {last['samples']} samples, bag complete")


def test_double_sigint_keeps_bag_readable(ros_env, tmp_path):
    """Two SIGINTs 10 ms apart to every node (what Ctrl-C on the launcher amounts to):
    the second one must not abort the recorder's bag closing (it did, leaving an MCAP
    without summary and no metadata.yaml, before run_node ignored SIGINT in its teardown).
    Every node exits 0: run_node's SIGINT handler raises no KeyboardInterrupt, so no
    second signal can land inside rclpy's logging of the first one."""
    files = S.param_files("hgdob")
    bag = str(tmp_path / "bag")
    procs = S.start_nodes(files, bag, {"loop.duration": repr(LONG)}, ros_env, tmp_path / "logs")
    try:
        S.wait_for_bag_data(bag, procs)
        time.sleep(0.5)
        for p in procs.values():
            p.send_signal(signal.SIGINT)
        time.sleep(0.01)
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        codes = S.wait_all(procs, 15.0)
    finally:
        S.kill_all(procs)
    print(f"[sigint x2] exit codes {codes}")
    assert all(c is not None for c in codes.values()), codes
    assert codes == {n: 0 for n in S.NODES}, (codes, S.logs_text(tmp_path / "logs"))
    _check_interrupted_bag(bag, S.merged_params(files, **{"loop.duration": LONG}))


def test_plant_killed_recorder_finishes(ros_env, tmp_path):
    """SIGKILL of the plant mid-run: no final status will ever come.  The recorder sees
    the status publisher gone, closes a readable bag and exits 3 (INCOMPLETE) within a
    few seconds instead of waiting for ever; observer and controller publish nothing
    more and stop on SIGINT with 0."""
    files = S.param_files("hgdob")
    bag = str(tmp_path / "bag")
    procs = S.start_nodes(files, bag, {"loop.duration": repr(LONG)}, ros_env, tmp_path / "logs")
    try:
        S.wait_for_bag_data(bag, procs)
        procs["plant"].kill()
        t0 = time.monotonic()
        rec = S.wait_all({"recorder": procs["recorder"]}, 20.0)["recorder"]
        waited = time.monotonic() - t0
        rest = {n: p for n, p in procs.items() if n in ("observer", "controller")}
        alive = {n: p.poll() is None for n, p in rest.items()}
        for p in rest.values():
            p.send_signal(signal.SIGINT)
        codes = S.wait_all(rest, 15.0)
    finally:
        S.kill_all(procs)
    logs = S.logs_text(tmp_path / "logs")
    print(f"[plant killed] recorder exit {rec} {waited:.1f} s after; observer/controller "
          f"alive {alive}, then {codes}")
    assert rec == 3, logs
    assert "left without a final status" in logs, logs
    assert waited < 10.0
    assert alive == {"observer": True, "controller": True}
    assert codes == {"observer": 0, "controller": 0}, logs
    data = bagio.read_bag(bag)
    n = len(data[topics.MEASUREMENT])
    assert n > 0 and np.all(np.isfinite(data[topics.COMMAND].effort))


def test_controller_killed_plant_ends_the_run(ros_env, tmp_path):
    """The stack started node by node (no launcher to notice), controller SIGKILLed
    mid-run in lockstep: the plant does not re-send its sample for ever.  It ends the
    run once no command came for ``loop.peer_timeout`` of its own running time and the
    controller's liveliness is lost -- final status ``ended``, reason "no controller",
    exit 3 -- and the recorder closes a readable bag marked incomplete (exit 3)."""
    files = S.param_files("hgdob")
    bag = str(tmp_path / "bag")
    procs = S.start_nodes(files, bag, {"loop.duration": repr(LONG),
                                       "loop.peer_timeout": "3.0"},
                          ros_env, tmp_path / "logs")
    try:
        S.wait_for_bag_data(bag, procs)
        procs["controller"].kill()
        t0 = time.monotonic()
        codes = S.wait_all({n: p for n, p in procs.items() if n != "controller"}, 60.0)
        waited = time.monotonic() - t0
    finally:
        S.kill_all(procs)
    logs = S.logs_text(tmp_path / "logs")
    print(f"[controller killed] exit codes {codes} {waited:.1f} s after the kill")
    assert codes == {"plant": 3, "observer": 0, "recorder": 3}, (codes, logs)
    assert waited < 3.0 + 20.0, waited
    last = json.loads(bagio.read_strings(bag, topics.STATUS)[-1][1])
    assert last["state"] == "ended" and last["reason"].startswith("no controller"), last
    custom = bagio.bag_summary(bag)["custom_data"]
    assert custom["r2r.complete"] == "false", custom
    data = bagio.read_bag(bag, [topics.MEASUREMENT, topics.COMMAND])
    assert len(data[topics.MEASUREMENT]) == last["samples"], last
    assert np.all(np.isfinite(data[topics.COMMAND].effort))


@pytest.mark.parametrize("target, inherited", [("launcher", "default"),
                                               ("launcher", "ignored"),
                                               ("group", "default")],
                         ids=["launcher", "launcher-inherited-SIG_IGN", "group"])
def test_sigint_to_launcher(target, inherited, ros_env, tmp_path):
    """SIGINT to ``python -m r2r_control.launcher`` (``launcher``: its pid only, as
    ``kill -INT``; ``group``: its whole process group, as Ctrl-C in a terminal): it
    stops the nodes (every node exits 0), says ``run INTERRUPTED`` and exits 130 (an
    interrupted run is not a good run), leaves no node behind, and the bag is closed and
    readable.  A launcher started with SIGINT ignored (``inherited``) still stops:
    run_stack installs its own handler."""
    files = S.param_files("hgdob")
    bag = str(tmp_path / "bag")
    cmd = [sys.executable, "-m", "r2r_control.launcher", "--bag", bag,
           "-p", f"loop.duration:={LONG!r}", "--timeout", "300"]
    for f in files:
        cmd += ["--params-file", f]
    out = tmp_path / "launcher.log"
    proc = S.popen(cmd, ros_env, out, cwd=str(tmp_path),   # node logs: tmp_path/log/runs/bag
                   sigint=inherited)
    try:
        S.wait_for_bag_data(bag, {"launcher": proc})
        time.sleep(0.5)
        print(f"[sigint] launcher started with SIGINT {inherited}: now "
              f"{S.sigint_state(proc.pid)}")
        if target == "group":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGINT)
        rc = proc.wait(40.0)
    finally:
        S.kill_all({"launcher": proc})
    text = out.read_text(errors="replace")
    print(f"[sigint] launcher ({target}) exited {rc}:\n{text[-600:]}")
    assert "interrupted" in text, text
    match = re.search(r"exit codes: (plant .*?, observer .*?, controller .*?, recorder [-\d]+)",
                      text)
    assert match, text
    codes = {k: int(v) for k, v in (item.split() for item in match.group(1).split(", "))}
    # no orphaned node: the pids the launcher reported are gone
    pids = [int(p) for p in re.findall(r"\(pid (\d+)\)", text)]
    assert len(pids) == 4, text
    for pid in pids:
        assert not pathlib.Path(f"/proc/{pid}").exists() or \
            "State:\tZ" in pathlib.Path(f"/proc/{pid}/status").read_text(), f"node {pid} alive"
    _check_interrupted_bag(bag, S.merged_params(files, **{"loop.duration": LONG}))
    assert "run INTERRUPTED" in text and "Traceback" not in text, text
    assert rc == 130, text
    assert codes == {n: 0 for n in S.NODES}, codes


# ----------------------------------------------------------------------------------------
# 4. an existing bag path
# ----------------------------------------------------------------------------------------

def test_existing_bag_path_refused(ros_env, tmp_path):
    """The recorder refuses a bag folder that exists (exit 2, the message names the
    path) and changes nothing in it."""
    from r2r_control.launcher import node_command
    existing = tmp_path / "old_bag"
    (existing / "sub").mkdir(parents=True)
    (existing / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9}\n")
    (existing / "old_bag_0.mcap").write_bytes(os.urandom(4096))
    (existing / "sub" / "notes.txt").write_text("keep me\n")
    before = S.tree_hashes(existing)
    mtimes = {p: p.stat().st_mtime_ns for p in existing.rglob("*")}
    cmd = node_command("recorder", S.param_files("hgdob"),
                       S.node_overrides("recorder", str(existing), {}), python=sys.executable)
    log = tmp_path / "recorder.log"
    proc = S.popen(cmd, ros_env, log)
    try:
        rc = proc.wait(30.0)
    finally:
        S.kill_all({"recorder": proc})
    text = log.read_text(errors="replace")
    print(f"[existing bag] recorder exited {rc}: {text.strip()[-400:]}")
    assert rc == 2, text
    assert str(existing) in text and "exists" in text, text
    assert S.tree_hashes(existing) == before
    assert {p: p.stat().st_mtime_ns for p in existing.rglob("*")} == mtimes


def test_launcher_refuses_existing_bag_path(tmp_path):
    from r2r_control.launcher import run_stack
    existing = tmp_path / "bag"
    existing.mkdir()
    with pytest.raises(FileExistsError, match=re.escape(str(existing))):
        run_stack(S.param_files("hgdob"), str(existing), log_dir=str(tmp_path / "logs"))
    assert list(existing.iterdir()) == []
