"""The launcher (``run_stack``) and the main job (``compare``) tell the truth about a run.

* the default timeout follows the work (samples), not only the run's duration;
* ``run OK`` / ``run ENDED EARLY: <reason>`` / ``run INTERRUPTED`` / ``run FAILED`` and
  the exit status (0 / 1 / 130 / 1) from the exit codes and the bag's last status;
* compare analyses a run that ended early, names it and exits 3;
* a signal to the launcher at any moment (also while the nodes still import) gives a
  clean stop: no traceback anywhere, exit 130, every node stopped with SIGINT (exit 0).

The unit tests fake the node processes (cheap); the last ones run real stacks.
"""

import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import time
import types

import pytest

from helpers import stack_common as S

from r2r_control import compare, launcher
from r2r_control.dataio import bagio, topics
from r2r_control.launcher import StackResult

NEAR_CORE = str(S.CONFIG / "scenario_near_core.yaml")
#: an unwinder 0.2 mm over its core: at 1 m/s it reaches the core after
#: pi (R0^2 - Rc^2) / (a v) = pi (0.0402^2 - 0.04^2) / 50e-6 = 1.01 s
NEAR_CORE_RADIUS = 0.0402


# ----------------------------------------------------------------------------------------
# 1. the default timeout
# ----------------------------------------------------------------------------------------

def test_default_timeout_follows_the_samples():
    assert launcher.default_timeout(10.0, 1000.0) == pytest.approx(60 + 200 + 0.005 * 10001)
    # the run that was killed at 100 s (20 x 2 s + 60 s) with 186 625 of 200 001 samples
    big = launcher.default_timeout(2.0, 100000.0)
    assert big == pytest.approx(60 + 40 + 0.005 * 200001)
    assert big > 1000.0
    assert launcher.default_timeout(2.0, 1000.0) < launcher.default_timeout(2.0, 2000.0)
    assert launcher.default_timeout(0.001, 1.0) >= 60.0


class FakePopen:
    """Popen of a node that exits at once with ``codes[node]``."""

    codes = {}
    started = []
    on_start = {}

    def __init__(self, cmd, **kwargs):
        self.node = cmd[cmd.index("-m") + 1].rsplit(".", 1)[1][:-len("_node")]
        self.kwargs = kwargs
        self.pid = 4242
        self.returncode = FakePopen.codes.get(self.node, 0)
        FakePopen.started.append((self.node, cmd))
        if self.node in FakePopen.on_start:
            FakePopen.on_start[self.node](cmd)

    def poll(self):
        return self.returncode

    def wait(self, timeout=None):
        return self.returncode

    def send_signal(self, sig):
        pass


@pytest.fixture
def fake_nodes(monkeypatch):
    FakePopen.codes, FakePopen.started, FakePopen.on_start = {}, [], {}
    monkeypatch.setattr(launcher, "subprocess", types.SimpleNamespace(
        Popen=FakePopen, STDOUT=subprocess.STDOUT, TimeoutExpired=subprocess.TimeoutExpired))
    return FakePopen


def test_run_stack_default_timeout_uses_the_rate(fake_nodes, tmp_path):
    res = launcher.run_stack([str(S.SCENARIO)], str(tmp_path / "bag"), log=lambda *a: None,
                             overrides={"loop.rate_hz": "100000.0", "loop.duration": "2.0"},
                             log_dir=str(tmp_path / "logs"))
    assert res.timeout == pytest.approx(launcher.default_timeout(2.0, 100000.0))
    res = launcher.run_stack([str(S.SCENARIO)], str(tmp_path / "bag2"), log=lambda *a: None,
                             log_dir=str(tmp_path / "logs2"))      # the file: 10 s, 1 kHz
    assert res.timeout == pytest.approx(launcher.default_timeout(10.0, 1000.0))
    res = launcher.run_stack([str(S.SCENARIO)], str(tmp_path / "bag3"), log=lambda *a: None,
                             timeout=7.0, log_dir=str(tmp_path / "logs3"))
    assert res.timeout == 7.0


def test_bag_name_too_long_refused_before_anything_starts(fake_nodes, tmp_path, capsys):
    """Issue 11: a bag basename over 255 bytes crashed the launcher with an OSError."""
    longest = "b" * (255 - len("_0.mcap"))
    launcher.check_bag_name(str(tmp_path / longest))             # fits exactly
    bag = str(tmp_path / (longest + "x"))
    with pytest.raises(ValueError, match="NAME_MAX"):
        launcher.check_bag_name(bag)
    assert launcher.main(["--params-file", str(S.SCENARIO), "--bag", bag]) == 2
    assert "NAME_MAX" in capsys.readouterr().err
    assert fake_nodes.started == [] and not os.path.exists(bag)


def test_two_bags_of_one_basename_keep_their_own_logs(fake_nodes, tmp_path, monkeypatch):
    """Issue 11: logs went to log/runs/<basename>, so bags a/run and b/run overwrote each
    other's logs."""
    monkeypatch.chdir(tmp_path)
    dirs = [launcher.run_stack([str(S.SCENARIO)], str(tmp_path / sub / "run"),
                               log=lambda *a: None).log_dir for sub in ("a", "b", "c")]
    assert dirs == [os.path.join("log", "runs", n) for n in ("run", "run.2", "run.3")], dirs
    assert all(os.path.isdir(d) for d in dirs)


def test_help_documents_the_timeout_and_exit_codes():
    out = subprocess.run([sys.executable, "-m", "r2r_control.launcher", "--help"],
                         capture_output=True, text=True, timeout=60).stdout
    flat = " ".join(out.split())
    assert "60 s + 20 x loop.duration + 5 ms per sample" in flat, out
    for text in ("130", "ENDED EARLY", "INTERRUPTED", "FAILED", "run OK"):
        assert text in flat, (text, out)


def test_plant_overrides_count_only_the_loop_nodes():
    for record in (True, False):
        o = launcher.node_overrides("plant", "/tmp/b", {}, "lockstep", record)
        assert o["plant.wait_for_subscribers"] == "2"
        assert o["plant.wait_for_recorder"] == ("true" if record else "false")


# ----------------------------------------------------------------------------------------
# 2. outcome and exit status
# ----------------------------------------------------------------------------------------

CODES_OK = {"plant": 0, "observer": 0, "controller": 0, "recorder": 0}


def _result(codes=None, status=None, interrupted=False, timed_out=False, sig=None):
    """A StackResult as run_stack builds it from exit codes and the bag's last status."""
    codes = dict(CODES_OK if codes is None else codes)
    state, reason, failed, incomplete, interrupted = launcher._outcome_of(
        codes, status, interrupted)
    return StackResult("/tmp/bag", codes, 1.0, "/tmp/logs", timed_out, failed, interrupted,
                       sig, state, reason, incomplete, status, 99.0)


CORE = "unwinder reached its core (r_u = 0.04 m <= core radius 0.04 m) at t = 1.01 s"
OUTCOMES = [
    # (codes, last status, interrupted, timed out) -> (outcome, exit code, text)
    (CODES_OK, {"state": "finished", "reason": ""}, False, False, "OK", 0, "run OK"),
    (CODES_OK, None, False, False, "OK", 0, "run OK"),             # no bag: from the codes
    ({**CODES_OK, "plant": 3}, {"state": "ended", "reason": CORE}, False, False,
     "ENDED EARLY", 1, f"run ENDED EARLY: {CORE}"),
    ({**CODES_OK, "plant": 3}, None, False, False, "ENDED EARLY", 1, "run ENDED EARLY: "),
    (CODES_OK, {"state": "ended", "reason": "interrupted"}, True, False,
     "INTERRUPTED", 130, "run INTERRUPTED: stopped by SIGTERM"),
    (CODES_OK, {"state": "running", "reason": ""}, True, False,
     "INTERRUPTED", 130, "run INTERRUPTED"),
    # the plant interrupted by someone else: not a good run either
    (CODES_OK, {"state": "ended", "reason": "interrupted"}, False, False,
     "INTERRUPTED", 130, "run INTERRUPTED: the plant was interrupted"),
    ({**CODES_OK, "recorder": 3}, {"state": "finished", "reason": ""}, False, False,
     "FAILED", 1, "run FAILED: the bag is incomplete (recorder exited 3)"),
    ({**CODES_OK, "controller": 1}, {"state": "finished", "reason": ""}, False, False,
     "FAILED", 1, "run FAILED: controller exited 1"),
    ({**CODES_OK, "plant": -9, "recorder": 3}, {"state": "running", "reason": ""}, False,
     False, "FAILED", 1, "run FAILED: plant exited -9"),
    (CODES_OK, {"state": "finished", "reason": ""}, False, True,
     "FAILED", 1, "run FAILED: timed out after 99 s"),
    (CODES_OK, {"state": "running", "reason": ""}, False, False,
     "FAILED", 1, "never reported the end of the run"),
]


@pytest.mark.parametrize("codes, status, interrupted, timed_out, outcome, code, text",
                         OUTCOMES)
def test_outcome(codes, status, interrupted, timed_out, outcome, code, text):
    r = _result(codes, status, interrupted, timed_out,
                signal.SIGTERM if interrupted else None)
    print(r.summary())
    assert r.outcome == outcome
    assert r.exit_code == code
    assert r.ok == (outcome == "OK")
    assert text in r.summary()
    assert "exit codes: plant" in r.summary()


@pytest.mark.parametrize("codes, status, interrupted, timed_out, outcome, code, text",
                         OUTCOMES[:5] + OUTCOMES[7:9])
def test_main_prints_the_outcome_and_exits_with_it(monkeypatch, capsys, codes, status,
                                                   interrupted, timed_out, outcome, code,
                                                   text):
    sig = signal.SIGTERM if interrupted else None
    monkeypatch.setattr(launcher, "run_stack", lambda *a, **k: _result(
        codes, status, interrupted, timed_out, sig))
    assert launcher.main(["--params-file", str(S.SCENARIO)]) == code
    out = capsys.readouterr().out
    assert text in out and f"run {outcome}" in out, out


def test_end_state_read_from_the_bag(fake_nodes, tmp_path):
    """run_stack takes the end state and its reason from the bag's last /r2r/status
    (here: the "recorder" writes an in-process bag that ended at the core)."""
    from r2r_control.dataio.run_data import write_result_bag
    from r2r_control.core.simulation import simulate

    files = [str(S.SCENARIO), NEAR_CORE]
    params = S.merged_params(files, **{"unwinder.initial_radius": NEAR_CORE_RADIUS,
                                       "loop.duration": 2.0})
    fake_nodes.codes = {"plant": 3}
    fake_nodes.on_start = {"recorder": lambda cmd: write_result_bag(
        simulate(params), next(a.split(":=", 1)[1] for a in cmd
                               if a.startswith("recorder.bag_path:=")))}
    r = launcher.run_stack(files, str(tmp_path / "bag"), log=lambda *a: None,
                           log_dir=str(tmp_path / "logs"))
    print(r.summary())
    assert r.end_state == "ended" and "core" in r.end_reason, r
    assert r.final_status["state"] == "ended"
    assert r.outcome == "ENDED EARLY" and r.exit_code == 1
    assert r.summary().startswith("run ENDED EARLY: unwinder reached its core")
    assert launcher.end_status(str(tmp_path / "missing")) is None


# ----------------------------------------------------------------------------------------
# 3. compare with a run that ended early / failed / was interrupted
# ----------------------------------------------------------------------------------------

def _fake_run_stack(outcome):
    """A run_stack that writes the in-process bag of the run and reports ``outcome``."""
    from r2r_control.dataio.run_data import write_result_bag
    from r2r_control.core.simulation import simulate

    def fake(param_files, bag, overrides=None, **_kw):
        params = S.merged_params(param_files, **{k: json.loads(v) if v[0].isdigit() else v
                                                 for k, v in (overrides or {}).items()})
        result = simulate(params)
        write_result_bag(result, bag)
        codes = dict(CODES_OK)
        status = {"state": "ended" if result.end_reason else "finished",
                  "reason": result.end_reason or ""}
        interrupted = False
        if outcome == "failed":
            codes["controller"] = 1
        elif outcome == "interrupted":
            interrupted, status = True, {"state": "ended", "reason": "interrupted"}
        elif result.end_reason:
            codes["plant"] = 3
        return _result(codes, status, interrupted, sig=signal.SIGINT if interrupted else None)
    return fake


@pytest.fixture
def near_core_file(tmp_path):
    path = tmp_path / "nearer_core.yaml"
    path.write_text(f"/**:\n  ros__parameters:\n    unwinder:\n"
                    f"      initial_radius: {NEAR_CORE_RADIUS}\n")
    return str(path)


@pytest.mark.parametrize("outcome, code", [("ended", 3), ("failed", 1), ("interrupted", 130)])
def test_compare_handles_the_outcome_of_a_stack_run(monkeypatch, capsys, tmp_path,
                                                    near_core_file, outcome, code):
    monkeypatch.setattr(launcher, "run_stack", _fake_run_stack(outcome))
    out_dir = tmp_path / "out"
    rc = compare.main(["--params-file", str(S.SCENARIO), "--params-file", near_core_file,
                       "--duration", "2.0", "--no-pi", "--no-figures",
                       "--output", str(out_dir)])
    cap = capsys.readouterr()
    print(cap.out, cap.err)
    assert rc == code
    if outcome == "ended":
        # every run analysed, named as ENDED EARLY, in the table file too
        assert cap.out.count("ENDED EARLY at t = 1.0") == 3, cap.out
        assert "3 of 3 run(s) ENDED EARLY" in cap.out
        table = (out_dir / "comparison.md").read_text()
        assert "ended early" in table and "unwinder reached its core" in table
        assert set(json.loads((out_dir / "comparison.json").read_text())) == {
            "smc_sat", "hgdob", "fuzzy"}
    elif outcome == "failed":
        assert "FAILED" in cap.err and "controller exited 1" in cap.err
        assert not (out_dir / "comparison.md").exists()
    else:
        assert "INTERRUPTED" in cap.err
    assert "Traceback" not in cap.out + cap.err


def test_compare_inprocess_ended_early_exits_3(tmp_path, near_core_file, capsys):
    rc = compare.main(["--backend", "inprocess", "--params-file", str(S.SCENARIO),
                       "--params-file", near_core_file, "--duration", "2.0", "--no-pi",
                       "--no-figures", "--output", str(tmp_path / "out")])
    out = capsys.readouterr().out
    assert rc == compare.EXIT_ENDED_EARLY, out
    assert "ENDED EARLY" in out


def test_compare_finished_runs_exit_0(tmp_path, capsys):
    rc = compare.main(["--backend", "inprocess", "--duration", "0.2", "--no-pi",
                       "--no-figures", "--output", str(tmp_path / "out")])
    assert rc == 0, capsys.readouterr().out


# ----------------------------------------------------------------------------------------
# 4. real stacks: a signal at any moment; a run that ends at the core
# ----------------------------------------------------------------------------------------

def _launcher(tmp_path, ros_env, *extra, duration=60.0, files=None):
    bag = str(tmp_path / "bag")
    cmd = [sys.executable, "-m", "r2r_control.launcher", "--bag", bag,
           "-p", f"loop.duration:={duration!r}", *extra]
    for f in files or S.param_files("hgdob"):
        cmd += ["--params-file", f]
    out = tmp_path / "launcher.log"
    proc = S.popen(cmd, ros_env, out, cwd=str(tmp_path))   # node logs: tmp/log/runs/bag
    return proc, bag, out


def _node_codes(text):
    m = re.search(r"exit codes: ([^)]*)\)", text)
    assert m, text
    if m.group(1) == "none started":
        return {}
    return {k: int(v) for k, v in (item.split() for item in m.group(1).split(", "))}


def _handles(pid, sig):
    try:
        text = pathlib.Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = int(re.search(r"SigCgt:\s*([0-9a-f]+)", text).group(1), 16)
    return bool(mask & (1 << (sig - 1)))


@pytest.mark.parametrize("sig, delay", [(signal.SIGTERM, "first line"), (signal.SIGTERM, 0.3),
                                        (signal.SIGTERM, 0.6), (signal.SIGINT, 0.5),
                                        (signal.SIGTERM, "running")],
                         ids=["SIGTERM-first-line", "SIGTERM-0.3s", "SIGTERM-0.6s",
                              "SIGINT-0.5s", "SIGTERM-running"])
def test_signal_to_launcher_at_any_moment(sig, delay, ros_env, tmp_path):
    """SIGTERM/SIGINT to the launcher while it or its nodes still start (0.3-0.8 s after
    its start the nodes are importing: a SIGINT there used to raise KeyboardInterrupt in
    each, four tracebacks and exit 1), as soon as its first line has run (its handlers
    are the first thing it installs; before that, during the interpreter's own start-up,
    a SIGTERM kills it with nothing started) or while the run goes: no traceback in any
    output, ``run INTERRUPTED``, exit 130, every started node exited 0 (stopped with
    SIGINT once its handler was in place), none left behind."""
    proc, bag, out = _launcher(tmp_path, ros_env)
    try:
        if delay == "running":
            S.wait_for_bag_data(bag, {"launcher": proc})
        elif delay == "first line":
            deadline = time.monotonic() + 30.0
            while not _handles(proc.pid, sig) and time.monotonic() < deadline:
                time.sleep(0.0005)
        else:
            time.sleep(delay)
        proc.send_signal(sig)
        rc = proc.wait(60.0)
    finally:
        S.kill_all({"launcher": proc})
    text = out.read_text(errors="replace")
    logs = tmp_path / "log" / "runs" / "bag"
    node_logs = {p.name: p.read_text(errors="replace") for p in logs.glob("*.log")} \
        if logs.is_dir() else {}
    print(f"[signal] {signal.Signals(sig).name} at {delay}: exit {rc}\n{text[-1500:]}")
    for name, body in {"launcher": text, **node_logs}.items():
        assert "Traceback" not in body and "KeyboardInterrupt" not in body, (name, body[-3000:])
    assert rc == 130, text
    assert "run INTERRUPTED" in text, text
    codes = _node_codes(text)
    assert all(c == 0 for c in codes.values()), (codes, node_logs)
    for pid in (int(p) for p in re.findall(r"\(pid (\d+)\)", text)):
        status = pathlib.Path(f"/proc/{pid}/status")
        assert not status.exists() or "State:\tZ" in status.read_text(), f"node {pid} alive"
    if delay == "running":
        assert set(codes) == set(S.NODES)
        assert (pathlib.Path(bag) / "metadata.yaml").is_file()


def test_run_that_ends_at_the_core_says_so(ros_env, tmp_path, near_core_file):
    """The plant ends the run at the unwinder's core (exit 3): the launcher lets the
    others end with the run, the recorder closes a complete bag, and it says ``run ENDED
    EARLY: unwinder reached its core ...`` and exits 1 -- never ``run OK``."""
    files = S.param_files("hgdob") + [near_core_file]
    proc, bag, out = _launcher(tmp_path, ros_env, duration=3.0, files=files)
    try:
        rc = proc.wait(180.0)
    finally:
        S.kill_all({"launcher": proc})
    text = out.read_text(errors="replace")
    print(f"[core] launcher exited {rc}:\n{text[-2500:]}")
    assert re.search(r"run ENDED EARLY: unwinder reached its core .* at t = 1\.0", text), text
    assert rc == 1, text
    assert _node_codes(text) == {"plant": 3, "observer": 0, "controller": 0, "recorder": 0}
    last = json.loads(bagio.read_strings(bag, topics.STATUS)[-1][1])
    assert last["state"] == "ended" and "core" in last["reason"], last
    counts = {t: v["count"] for t, v in bagio.bag_summary(bag)["topics"].items()
              if t in S.SIGNAL_TOPICS}
    print(f"[core] {last['samples']} samples; bag counts {counts}")
    assert counts == {t: last["samples"] for t in S.SIGNAL_TOPICS}, (counts, last)
