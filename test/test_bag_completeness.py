"""Incomplete bags are never analysed silently (issue 10).

``run_data.bag_completeness`` on synthetic bags written sample by sample with
``bagio.BagWriter`` (chosen samples left out, chosen statuses and recorder marks), and
what ``load_run`` and the ``report`` command make of them: the stderr warnings, the
``metrics.json`` fields, the exit codes with and without ``--allow-incomplete``, and
metrics that need the whole run (settling time) being null instead of 0.
"""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from r2r_control.dataio import bagio, run_data, topics
from r2r_control import report as R
from r2r_control.dataio.run_data import bag_completeness, load_run, write_result_bag
from r2r_control.core import parameters as P
from r2r_control.core.values import INTERNAL_LABELS, ControlOutput
from r2r_control.core.observers import ESTIMATE_LABELS
from r2r_control.core.simulation import MEASUREMENT_LABELS, TRUTH_LABELS, SimulationResult, simulate

RATE = 1000.0
N = 1001                       # 1 s at 1 kHz: samples 0..1000
PERIOD_NS = 1_000_000
ALL = tuple(topics.SIGNAL_TOPICS)
ANSWERS = (topics.COMMAND, topics.ESTIMATE, topics.INTERNALS)


def _step_tension(t):
    # 40 N -> 50 N: rise to 51 N at 0.1 s (10 % overshoot), then the error
    # 1 - 4.9 (t - 0.1) reaches the 0.2 N band between 0.263 and 0.264 s (as in
    # test_report.test_metrics_of_a_synthetic_step_response): settling time 0.264 s.
    return np.interp(t, [0.0, 0.1, 0.1 + 1 / 4.9, 10.0], [40.0, 51.0, 50.0, 50.0])


def _run(mode="lockstep", n=N):
    """A 1 kHz step response of ``n`` samples (loop.duration 1 s) as a SimulationResult."""
    t = np.arange(n) / RATE
    params = P.validate({**P.defaults(), "loop.duration": 1.0, "loop.rate_hz": RATE,
                         "loop.mode": mode})
    T = _step_tension(t)
    truth = {k: np.zeros(n) for k in TRUTH_LABELS}
    truth.update(t=t.copy(), tension=T, omega_u=np.full(n, 10.0), omega_r=np.full(n, 20.0),
                 r_u=np.full(n, 0.1), r_r=np.full(n, 0.05), J_u=np.full(n, 1.5),
                 J_r=np.full(n, 1.0), d_T=0.9 * np.sin(3 * t))
    meas = {k: np.zeros(n) for k in MEASUREMENT_LABELS}
    meas.update(t=t.copy(), tension=T.copy(), omega_u=np.full(n, 10.0),
                omega_r=np.full(n, 20.0), line_speed=np.full(n, 1.0))
    est = {"d_T": 0.9 * np.sin(3 * t), "d_u": np.zeros(n), "d_r": np.zeros(n)}
    control = {k: np.zeros(n) for k in ControlOutput._fields}
    control.update(t=t.copy(), tension_ref=np.full(n, 50.0), line_speed_ref=np.full(n, 1.0),
                   torque_u=np.full(n, 5.0), torque_r=np.full(n, 2.0))
    return SimulationResult(params=params, measurement=meas, truth=truth, estimate=est,
                            control=control, end_reason=None)


def _status(state, samples, **extra):
    return {"state": state, "step": samples - 1, "t": (samples - 1) / RATE,
            "samples": samples, "reason": "", "mode": "lockstep", "dropped_samples": 0,
            **extra}


def _write(path, result, *, statuses, drop=None, custom_data=None, samples=None):
    """Write ``result`` as the stack records it, leaving out ``drop[topic]`` (sample
    indices), with the ``statuses`` (dicts) in this order after the samples."""
    drop = {t: set(v) for t, v in (drop or {}).items()}
    n = len(result.measurement["t"]) if samples is None else samples
    m, tr, e, c = result.measurement, result.truth, result.estimate, result.control
    with bagio.BagWriter(path, run_parameters=result.params, custom_data=custom_data) as bag:
        for topic, msgtype in topics.RECORDED_TOPICS.items():
            bag.add_topic(topic, msgtype, latched=topic in topics.LATCHED_TOPICS)
        bag.write_string(topics.STATUS, 0, json.dumps(_status("running", 1)))
        for k in range(n):
            stamp = k * PERIOD_NS

            def keep(topic):
                return k not in drop.get(topic, ())

            if keep(topics.MEASUREMENT):
                bag.write_joint_state(topics.MEASUREMENT, stamp, topics.MEASUREMENT_NAMES,
                                      (m["theta_u"][k], m["theta_r"][k], m["web_length"][k]),
                                      (m["omega_u"][k], m["omega_r"][k], m["line_speed"][k]),
                                      (m["torque_u"][k], m["torque_r"][k], m["tension"][k]))
            if keep(topics.TRUTH):
                bag.write_joint_state(topics.TRUTH, stamp, topics.TRUTH_LABELS,
                                      effort=[tr[x][k] for x in topics.TRUTH_LABELS])
            if keep(topics.ESTIMATE):
                bag.write_joint_state(topics.ESTIMATE, stamp, ESTIMATE_LABELS,
                                      effort=[e[x][k] for x in ESTIMATE_LABELS])
            if keep(topics.COMMAND):
                bag.write_joint_state(topics.COMMAND, stamp, topics.COMMAND_NAMES,
                                      effort=(c["torque_u"][k], c["torque_r"][k]))
            if keep(topics.INTERNALS):
                bag.write_joint_state(topics.INTERNALS, stamp, INTERNAL_LABELS,
                                      effort=[c[x][k] for x in INTERNAL_LABELS])
        for status in statuses:
            bag.write_string(topics.STATUS, (n - 1) * PERIOD_NS, json.dumps(status))
    return str(path)


def _cli(args, env, timeout=120):
    return subprocess.run([sys.executable, "-m", "r2r_control.report", *map(str, args)],
                          env=env, capture_output=True, text=True, timeout=timeout)


def _strict_json(path):
    def bad(constant):
        raise ValueError(f"non-standard JSON constant {constant}")
    with open(path, encoding="utf-8") as fh:
        return json.load(fh, parse_constant=bad)


def _warnings(stderr):
    return [ln for ln in stderr.splitlines() if ln.startswith("WARNING: ")]


# ------------------------------------------------------------------------------------
# bag_completeness
# ------------------------------------------------------------------------------------
def test_complete_run(tmp_path, capsys):
    bag = _write(tmp_path / "complete", _run(), statuses=[_status("finished", N)])
    c = bag_completeness(bag)
    assert c.complete is True
    assert c.reasons == [] and c.missing == {} and c.warnings() == []
    assert c.end_state == "finished" and c.samples_expected == N
    assert c.ended_early is False and c.end_reason is None
    assert c.mark is None and c.mode == "lockstep"
    run = load_run(bag)
    assert run.completeness == c
    assert capsys.readouterr().err == ""                # nothing to warn about
    m = R.run_metrics(run)
    assert m["complete"] is True and m["missing"] == {} and m["incomplete_reasons"] == []
    assert m["settling_time"] == pytest.approx(0.264, abs=1e-9)
    assert m["overshoot_pct"] == pytest.approx(10.0, rel=1e-9)


def test_in_process_bags_are_complete_and_marked(tmp_path):
    for name, result in (("full", simulate(loop__duration=0.2)),
                         ("ended", simulate(loop__duration=0.2,
                                            unwinder__initial_radius=0.04001))):
        bag = write_result_bag(result, str(tmp_path / name))
        c = bag_completeness(bag)
        assert c.complete, (name, c.reasons)
        assert c.mark is True and c.missing == {}
        assert c.samples_expected == len(result.t)
        custom = bagio.bag_summary(bag)["custom_data"]
        assert custom[bagio.CUSTOM_KEY_COMPLETE] == "true"
        assert json.loads(custom[bagio.CUSTOM_KEY_END_STATUS])["samples"] == len(result.t)
        assert c.ended_early is bool(result.end_reason)
        assert c.end_reason == result.end_reason


def test_missing_samples_counted_per_topic(tmp_path, capsys):
    bag = _write(tmp_path / "holes", _run(), statuses=[_status("finished", N)],
                 drop={topics.COMMAND: range(100, 150), topics.ESTIMATE: [700],
                       topics.TRUTH: [1000]})
    c = bag_completeness(bag)
    assert c.complete is False
    assert c.missing == {topics.COMMAND: 50, topics.ESTIMATE: 1, topics.TRUTH: 1}
    assert c.reasons == [
        "/r2r/command misses 50 of 1001 samples; first missing: sample 100, t = 0.1 s",
        "/r2r/disturbance_estimate misses 1 of 1001 samples; first missing: sample 700, "
        "t = 0.7 s",
        "/r2r/truth misses 1 of 1001 samples; first missing: sample 1000, t = 1 s",
    ]
    assert c.end_state == "finished" and c.ended_early is False
    run = load_run(bag)
    err = capsys.readouterr().err.splitlines()
    assert err == [f"WARNING: bag {bag} is INCOMPLETE: {r}" for r in c.reasons]
    assert run.completeness.missing == c.missing
    # the library can refuse too
    with pytest.raises(run_data.IncompleteBag, match="/r2r/command misses 50 of 1001"):
        load_run(bag, allow_incomplete=False)
    # a metric that needs the whole run is not reported for an incomplete one
    m = R.run_metrics(run)
    assert m["complete"] is False
    assert math.isnan(m["settling_time"]) and math.isnan(m["overshoot_pct"])
    assert math.isnan(m["tension_step"])


def test_no_end_status(tmp_path):
    # all samples, but the last status says "running": the end of the run is unknown
    bag = _write(tmp_path / "running", _run(), statuses=[])
    c = bag_completeness(bag)
    assert c.complete is False and c.missing == {}
    assert c.end_state == "running" and c.samples_expected == N
    assert c.reasons == [
        "no end-of-run status: the last /r2r/status is 'running' (step 0), not "
        "finished/ended: the run was cut short (plant killed, or recording stopped "
        "before the end)"]
    # cut after 600 samples: every topic misses the 401 planned samples 600..1000
    cut = _write(tmp_path / "cut", _run(), statuses=[], samples=600)
    c = bag_completeness(cut)
    assert c.samples_expected == N
    assert c.missing == {t: 401 for t in ALL}
    assert c.reasons[1:] == [f"{t} misses 401 of 1001 samples; first missing: sample 600, "
                             "t = 0.6 s" for t in ALL]


def test_recorder_mark_false_is_authoritative(tmp_path):
    why = "the plant left without a final status (recorded 1001 measurements)"
    custom = {bagio.CUSTOM_KEY_COMPLETE: "false", bagio.CUSTOM_KEY_INCOMPLETE_REASON: why,
              bagio.CUSTOM_KEY_MISSING: json.dumps({topics.ESTIMATE: 3, topics.COMMAND: 0}),
              bagio.CUSTOM_KEY_END_STATUS: ""}
    # the content alone looks complete: the mark decides
    bag = _write(tmp_path / "marked", _run(), statuses=[_status("finished", N)],
                 custom_data=custom)
    c = bag_completeness(bag)
    assert c.complete is False and c.mark is False
    assert c.missing == {topics.ESTIMATE: 3}
    assert c.reasons == [f"the recorder marked it incomplete: {why} (recorder's count of "
                         "missing samples: /r2r/disturbance_estimate 3)"]


def test_recorder_mark_true_merged_with_the_content(tmp_path):
    end = _status("finished", N)
    custom = {bagio.CUSTOM_KEY_COMPLETE: "true", bagio.CUSTOM_KEY_MISSING: "{}",
              bagio.CUSTOM_KEY_END_STATUS: json.dumps(end)}
    # a writer that knows the run is whole stands for the missing final status ...
    bag = _write(tmp_path / "true_no_status", _run(), statuses=[], custom_data=custom)
    c = bag_completeness(bag)
    assert c.complete is True and c.mark is True and c.end_state == "finished"
    # ... but not for samples the bag lacks
    bag = _write(tmp_path / "true_holes", _run(), statuses=[end], custom_data=custom,
                 drop={topics.INTERNALS: [0, 1, 2]})
    c = bag_completeness(bag)
    assert c.complete is False and c.missing == {topics.INTERNALS: 3}


def test_interrupted_run_ended_early_but_complete(tmp_path, capsys):
    # Ctrl-C after 401 samples: the plant says ended/interrupted; every sample is there
    n = 401
    bag = _write(tmp_path / "interrupted", _run(n=n),
                 statuses=[_status("ended", n, reason="interrupted")])
    c = bag_completeness(bag)
    assert c.complete is True and c.reasons == [] and c.missing == {}
    assert c.ended_early is True and c.end_reason == "interrupted"
    assert c.end_state == "ended" and c.samples_expected == n
    run = load_run(bag)
    assert capsys.readouterr().err == ""
    assert run.end_reason == "interrupted"
    # a run that ended early with missing samples is both
    bag = _write(tmp_path / "interrupted_holes", _run(n=n),
                 statuses=[_status("ended", n, reason="interrupted")],
                 drop={topics.MEASUREMENT: [400]})
    c = bag_completeness(bag)
    assert c.complete is False and c.ended_early is True
    assert c.missing == {topics.MEASUREMENT: 1}


def test_realtime_dropped_samples_are_not_missing(tmp_path):
    dropped = [10, 200, 201, 555, 900]          # the plant's fault injection
    late = [300, 301, 302]                      # commands that never came (real time)
    end = _status("finished", N, mode="realtime", dropped_samples=len(dropped))
    lossy = {topics.MEASUREMENT: dropped, topics.COMMAND: dropped + late,
             topics.ESTIMATE: dropped, topics.INTERNALS: dropped + [999]}
    bag = _write(tmp_path / "rt", _run("realtime"), statuses=[end], drop=lossy)
    c = bag_completeness(bag)
    assert c.complete is True, c.reasons
    assert c.missing == {} and c.mode == "realtime" and c.dropped_samples == 5
    # two measurements more than the plant dropped, and one truth sample: counted
    lossy[topics.MEASUREMENT] = dropped + [700, 701]
    bag = _write(tmp_path / "rt_lost", _run("realtime"), statuses=[end],
                 drop={**lossy, topics.TRUTH: [5]})
    c = bag_completeness(bag)
    assert c.complete is False
    assert c.missing == {topics.MEASUREMENT: 2, topics.TRUTH: 1}
    assert c.reasons == [
        "/r2r/measurement misses 7 of 1001 samples, 5 of them dropped on purpose by the "
        "plant (dropped_samples 5): 2 lost; first missing: sample 10, t = 0.01 s",
        "/r2r/truth misses 1 of 1001 samples; first missing: sample 5, t = 0.005 s"]
    # in lockstep the same holes are all counted
    bag = _write(tmp_path / "lockstep", _run(), statuses=[_status("finished", N)],
                 drop=lossy)
    c = bag_completeness(bag)
    assert c.missing == {topics.MEASUREMENT: 7, topics.COMMAND: 8, topics.ESTIMATE: 5,
                         topics.INTERNALS: 6}


def test_recovered_bag_does_not_keep_the_true_mark(tmp_path):
    result = simulate(loop__duration=3.0)       # several 1 MiB MCAP chunks
    bag = write_result_bag(result, str(tmp_path / "run"))
    mcap = [f for f in os.listdir(bag) if f.endswith(".mcap")][0]
    path = os.path.join(bag, mcap)
    with open(path, "r+b") as fh:
        fh.truncate(os.path.getsize(path) // 2)
    bagio.recover_bag(bag)
    assert bagio.bag_summary(bag)["custom_data"][bagio.CUSTOM_KEY_COMPLETE] == "true"
    c = bag_completeness(bag)
    assert c.complete is False and c.mark is None
    n = len(load_run(bag, warn=None).t)
    assert c.samples_expected == len(result.t) == 3001
    assert c.missing[topics.MEASUREMENT] == 3001 - n > 0


def test_metrics_need_the_start_of_the_run():
    # data from t = 0.5 s on only (e.g. a recorder that joined late): the step at t = 0
    # is not in the data, so no settling time (it would read 0 s) and no overshoot
    run = _run()
    sel = run.measurement["t"] >= 0.5
    for group in (run.measurement, run.truth, run.estimate, run.control):
        for k in list(group):
            group[k] = group[k][sel]
    m = R.run_metrics(run)
    assert math.isnan(m["settling_time"]) and math.isnan(m["tension_step"])
    assert math.isnan(m["overshoot_pct"]) and math.isnan(m["settling_band"])
    assert m["tension_rms"] == 0.0                     # what the data do cover
    # a run shorter than the transient has no total variation, not 0
    short = _run(n=100)
    m = R.run_metrics(short, transient=0.5)
    assert math.isnan(m["torque_u_tv_total"]) and math.isnan(m["tension_rms"])
    assert m["settling_time"] != 0.0


# ------------------------------------------------------------------------------------
# The report command
# ------------------------------------------------------------------------------------
def test_report_complete_and_interrupted_runs_exit_0(tmp_path, ros_env):
    full = _write(tmp_path / "full", _run(), statuses=[_status("finished", N)])
    cut = _write(tmp_path / "interrupted", _run(n=401),
                 statuses=[_status("ended", 401, reason="interrupted")])
    out = tmp_path / "out"
    proc = _cli([full, cut, "--output", out, "--max-points", 2000], ros_env)
    assert proc.returncode == 0, proc.stderr
    assert _warnings(proc.stderr) == [] and "INCOMPLETE" not in proc.stderr
    assert "ended early: interrupted" in proc.stdout
    runs = _strict_json(out / "metrics.json")["runs"]
    assert runs["full"]["complete"] is True and runs["full"]["missing"] == {}
    assert runs["full"]["incomplete_reasons"] == [] and runs["full"]["ended_early"] is False
    assert runs["full"]["end_reason"] is None
    assert runs["full"]["settling_time"] == pytest.approx(0.264, abs=1e-9)
    r = runs["interrupted"]
    assert r["complete"] is True and r["ended_early"] is True
    assert r["end_reason"] == "interrupted" and r["samples"] == 401
    assert r["settling_time"] == pytest.approx(0.264, abs=1e-9)
    md = (out / "metrics.md").read_text()
    assert "yes (ended early: interrupted)" in md


def test_report_incomplete_bag_exit_3_unless_allowed(tmp_path, ros_env):
    # the measurements of the first 0.5 s are missing: before issue 10 the report said
    # "settling 0 s, overshoot n/a" and exited 0
    bag = _write(tmp_path / "late_start", _run(), statuses=[_status("finished", N)],
                 drop={topics.MEASUREMENT: range(500), topics.COMMAND: [800, 801]})
    expected = [
        f"WARNING: bag {bag} is INCOMPLETE: /r2r/measurement misses 500 of 1001 samples; "
        "first missing: sample 0, t = 0 s",
        f"WARNING: bag {bag} is INCOMPLETE: /r2r/command misses 2 of 1001 samples; "
        "first missing: sample 800, t = 0.8 s"]
    for extra, code in (([], 3), (["--allow-incomplete"], 0)):
        out = tmp_path / f"out{code}"
        proc = _cli([bag, "--output", out, "--max-points", 2000, *extra], ros_env)
        assert proc.returncode == code, proc.stderr
        assert "Traceback" not in proc.stderr
        assert _warnings(proc.stderr) == expected
        assert "1 of 1 bags INCOMPLETE (late_start)" in proc.stderr
        assert ("--allow-incomplete" in proc.stderr.splitlines()[-1])
        row = _strict_json(out / "metrics.json")["runs"]["late_start"]
        assert row["complete"] is False
        assert row["missing"] == {topics.MEASUREMENT: 500, topics.COMMAND: 2}
        assert row["incomplete_reasons"] == [w.split("INCOMPLETE: ", 1)[1] for w in expected]
        assert row["ended_early"] is False and row["end_reason"] is None
        assert row["samples"] == 501 and row["samples_expected"] == N
        # never 0 for what the data cannot tell
        assert row["settling_time"] is None and row["overshoot_pct"] is None
        assert row["tension_step"] is None
        assert (out / "fig08_tension.png").is_file()
        assert "NO (2 problems" in (out / "metrics.md").read_text()


def test_report_no_end_status_and_recorder_mark(tmp_path, ros_env):
    running = _write(tmp_path / "running", _run(), statuses=[])
    why = "500 of 1001 measurements arrived within recorder.finish_timeout"
    marked = _write(tmp_path / "marked", _run(), statuses=[_status("finished", N)],
                    custom_data={bagio.CUSTOM_KEY_COMPLETE: "false",
                                 bagio.CUSTOM_KEY_INCOMPLETE_REASON: why,
                                 bagio.CUSTOM_KEY_MISSING:
                                     json.dumps({topics.MEASUREMENT: 501})})
    proc = _cli([running, marked, "--output", tmp_path / "out", "--max-points", 2000],
                ros_env)
    assert proc.returncode == 3, proc.stderr
    assert _warnings(proc.stderr) == [
        f"WARNING: bag {running} is INCOMPLETE: no end-of-run status: the last /r2r/status "
        "is 'running' (step 0), not finished/ended: the run was cut short (plant killed, or "
        "recording stopped before the end)",
        f"WARNING: bag {marked} is INCOMPLETE: the recorder marked it incomplete: {why} "
        "(recorder's count of missing samples: /r2r/measurement 501)"]
    assert "2 of 2 bags INCOMPLETE (running, marked)" in proc.stderr
    runs = _strict_json(tmp_path / "out" / "metrics.json")["runs"]
    assert runs["running"]["complete"] is False and runs["running"]["missing"] == {}
    assert runs["marked"]["complete"] is False
    assert runs["marked"]["missing"] == {topics.MEASUREMENT: 501}
    assert runs["marked"]["settling_time"] is None
