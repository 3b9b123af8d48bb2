"""r2r_control.report: figures, metrics against hand-computed values, error handling."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from r2r_control.dataio import bagio, topics
from r2r_control.dataio.run_data import write_result_bag
from r2r_control.core import parameters as P
from r2r_control.core.values import INTERNAL_LABELS, ControlOutput
from r2r_control.core.observers import ESTIMATE_LABELS
from r2r_control.core.simulation import (MEASUREMENT_LABELS, TRUTH_LABELS, SimulationResult,
                                         simulate)
from r2r_control import report as R

RATE = 1000.0


def _synthetic(tension, *, duration=2.0, line_speed_err=None, est_offsets=None):
    """A SimulationResult with chosen signals: t = k / 1 kHz over ``duration`` s.

    ``tension`` is a function of t (true and measured tension), the set points are
    T_d = 50 N and v_ref = 1 m/s, d_T = 0.9 sin 3t, d_u = 0.3 sin 3t, d_r = 0.6 sin 3t.
    """
    n = int(round(duration * RATE)) + 1
    t = np.arange(n) / RATE
    params = P.validate(P.defaults())
    r_r = np.full(n, 0.05)
    v_err = np.zeros(n) if line_speed_err is None else line_speed_err(t)
    omega_r = (1.0 + v_err) / r_r
    T = tension(t)
    truth = {k: np.zeros(n) for k in TRUTH_LABELS}
    truth.update(t=t.copy(), tension=T, omega_u=np.full(n, 10.0), omega_r=omega_r,
                 r_u=np.full(n, 0.1), r_r=r_r, J_u=np.full(n, 1.5), J_r=np.full(n, 1.0),
                 d_T=0.9 * np.sin(3 * t), d_u=0.3 * np.sin(3 * t), d_r=0.6 * np.sin(3 * t))
    meas = {k: np.zeros(n) for k in MEASUREMENT_LABELS}
    meas.update(t=t.copy(), tension=T.copy(), omega_u=truth["omega_u"].copy(),
                omega_r=omega_r.copy(), line_speed=omega_r * r_r)
    offsets = est_offsets or (lambda tt: (0 * tt, 0 * tt, 0 * tt))
    o_T, o_u, o_r = offsets(t)
    est = {"d_T": truth["d_T"] + o_T, "d_u": truth["d_u"] + o_u, "d_r": truth["d_r"] + o_r}
    assert tuple(est) == ESTIMATE_LABELS
    control = {k: np.zeros(n) for k in ControlOutput._fields}
    control.update(t=t.copy(), tension_ref=np.full(n, 50.0), line_speed_ref=np.full(n, 1.0),
                   torque_u=np.full(n, 5.0),
                   torque_r=np.where(np.arange(n) % 2 == 0, 1.0, -1.0))
    return SimulationResult(params=params, measurement=meas, truth=truth, estimate=est,
                            control=control, end_reason=None)


def _strict_json(path):
    def bad(constant):
        raise ValueError(f"non-standard JSON constant {constant}")
    with open(path, encoding="utf-8") as fh:
        return json.load(fh, parse_constant=bad)


def _cli(args, env, timeout=60):
    return subprocess.run([sys.executable, "-m", "r2r_control.report", *map(str, args)],
                          env=env, capture_output=True, text=True, timeout=timeout)


# ------------------------------------------------------------------------------------
# Figures
# ------------------------------------------------------------------------------------
def test_every_figure_and_metrics_written(tmp_path):
    bags = []
    for name, obs in (("smc_sat", "none"), ("hgdob", "hgdob")):
        bags.append(write_result_bag(simulate(loop__duration=2.0, observer__type=obs),
                                     str(tmp_path / name)))
    out = tmp_path / "report"
    lines = []
    rows = R.report(bags, str(out), log=lines.append)
    assert list(rows) == ["smc_sat", "hgdob"]
    for name in R.FIGURES:
        path = out / name
        assert path.is_file(), name
        assert path.stat().st_size > 20_000, f"{name} is suspiciously small"
        import matplotlib.image
        img = matplotlib.image.imread(str(path))
        assert img.std() > 0.01, f"{name} looks blank"
    # progress: one line per bag with its name and sample count
    assert any("smc_sat" in ln and "2001 samples" in ln for ln in lines), lines
    md = (out / "metrics.md").read_text()
    assert "| smc_sat |" in md and "| hgdob |" in md and "settling" in md
    data = _strict_json(out / "metrics.json")
    assert data["runs"]["hgdob"]["params"]["observer.type"] == "hgdob"
    assert data["runs"]["smc_sat"]["params"]["observer.type"] == "none"
    assert data["runs"]["hgdob"]["params"]["loop.rate_hz"] == 1000.0
    assert data["runs"]["hgdob"]["params"]["plant.noise.seed"] == 0
    for key in ("plant.mismatch.inertia_scale", "plant.mismatch.friction_scale",
                "plant.mismatch.modulus_scale", "controller.switching", "loop.mode"):
        assert key in data["runs"]["hgdob"]["params"]
    # the observer is what cuts the tension error
    assert data["runs"]["hgdob"]["tension_rms"] < 0.2 * data["runs"]["smc_sat"]["tension_rms"]
    assert data["same_across_runs"]["d_T"] is True
    # an in-process run has no /diagnostics: its health is unknown, not "OK"
    assert data["runs"]["hgdob"]["health"] is None
    assert any("the health" in ln and ln.endswith(": not recorded") for ln in lines), lines


# ------------------------------------------------------------------------------------
# Metrics on synthetic bags with known errors
# ------------------------------------------------------------------------------------
def test_metrics_of_a_synthetic_sine_bag(tmp_path):
    # T = T_d + 0.1 sin(2 pi t): after t = 0.5 s, samples k = 500..2000 are 1.5 periods
    # (sum of sin^2 over 1500 samples = 750) plus the sample at 2.0 s (sin = 0).
    result = _synthetic(lambda t: 50.0 + 0.1 * np.sin(2 * np.pi * t),
                        line_speed_err=lambda t: 0.01 * np.cos(2 * np.pi * t),
                        est_offsets=lambda t: (np.full(t.size, 0.05), np.full(t.size, -0.02),
                                               0.03 * np.sin(2 * np.pi * t)))
    bag = write_result_bag(result, str(tmp_path / "sine"))
    rows = R.report([bag], str(tmp_path / "out"), figures=False, log=None)
    m = rows["sine"]
    n_after = 1501
    assert m["samples"] == 2001
    assert m["tension_rms"] == pytest.approx(0.1 * math.sqrt(750 / n_after), rel=1e-9)
    assert m["tension_rms"] == pytest.approx(0.1 / math.sqrt(2), rel=1e-3)
    assert m["tension_peak"] == pytest.approx(0.1, rel=1e-9)
    # cos^2 sums to 750 over the 1.5 periods, plus 1 at t = 2.0 s
    assert m["line_speed_rms"] == pytest.approx(0.01 * math.sqrt(751 / n_after), rel=1e-6)
    assert m["line_speed_peak"] == pytest.approx(0.01, rel=1e-6)
    assert m["d_T_err_rms"] == pytest.approx(0.05, rel=1e-9)
    assert m["d_u_err_rms"] == pytest.approx(0.02, rel=1e-9)
    assert m["d_r_err_rms"] == pytest.approx(0.03 * math.sqrt(750 / n_after), rel=1e-9)
    # M_u = 5 N m constant; M_r alternates +-1 every sample: 1500 jumps of 2 N m in 1.5 s
    assert m["torque_u_rms"] == pytest.approx(5.0)
    assert m["torque_u_tv"] == 0.0 and m["torque_u_tv_total"] == 0.0
    assert m["torque_r_rms"] == pytest.approx(1.0)
    assert m["torque_r_tv_total"] == pytest.approx(3000.0)
    assert m["torque_r_tv"] == pytest.approx(2000.0)
    # starts on the set point: no overshoot to speak of, band = the 0.1 N minimum
    assert m["tension_step"] == 0.0
    assert m["settling_band"] == pytest.approx(R.SETTLING_MIN)
    assert math.isnan(m["overshoot_pct"])
    data = _strict_json(tmp_path / "out" / "metrics.json")
    assert data["runs"]["sine"]["overshoot_pct"] is None       # NaN -> null
    assert data["runs"]["sine"]["tension_rms"] == pytest.approx(m["tension_rms"])
    # another transient changes the window: 1.5 s -> samples 1000..2000 (1 period + 1)
    rows = R.report([bag], str(tmp_path / "out1"), transient=1.0, figures=False, log=None)
    assert rows["sine"]["tension_rms"] == pytest.approx(0.1 * math.sqrt(500 / 1001), rel=1e-9)


def test_metrics_of_a_synthetic_step_response(tmp_path):
    # 40 N -> 50 N: linear rise to 51 N at 0.1 s (10 % overshoot), then the error
    # e = 1 - 4.9 (t - 0.1) decays to 0 at t = 0.1 + 1/4.9 and stays there.  Band:
    # max(2 % of 10 N, 0.1 N) = 0.2 N; e(0.263 s) = 0.2013 > 0.2, e(0.264 s) = 0.1964.
    def tension(t):
        return np.interp(t, [0.0, 0.1, 0.1 + 1 / 4.9, 10.0], [40.0, 51.0, 50.0, 50.0])

    bag = write_result_bag(_synthetic(tension), str(tmp_path / "step"))
    out = tmp_path / "out"
    rows = R.report([bag], str(out), labels=["the step"], figures=False, log=None)
    m = rows["the step"]
    assert m["tension_step"] == pytest.approx(10.0)
    assert m["settling_band"] == pytest.approx(0.2)
    assert m["settling_time"] == pytest.approx(0.264, abs=1e-9)
    assert m["overshoot_pct"] == pytest.approx(10.0, rel=1e-9)
    assert m["tension_rms"] == 0.0 and m["tension_peak"] == 0.0
    assert "| the step |" in (out / "metrics.md").read_text()


def test_metric_functions_edge_cases():
    t = np.arange(1001) / 1000.0
    # never settles: the last sample is outside the band
    assert math.isnan(R.settling_time(t, np.where(t > 0.9, 1.0, 0.0), 0.1))
    assert R.settling_time(t, np.zeros_like(t), 0.1) == 0.0
    # undershooting step from above (T starts at 60 N, T_d = 50 N, dips to 49 N)
    T = np.interp(t, [0.0, 0.1, 0.2, 1.0], [60.0, 49.0, 50.0, 50.0])
    ref = np.full_like(t, 50.0)
    assert R.tension_step(T, ref) == -10.0
    assert R.overshoot(T, ref) == pytest.approx(10.0)
    assert R.overshoot(np.full_like(t, 50.0), ref) != R.overshoot(np.full_like(t, 50.0), ref)
    # monotone approach: no overshoot
    assert R.overshoot(np.interp(t, [0, 0.1, 1], [40, 50, 50]), ref) == 0.0
    assert R.settling_band(10.0) == pytest.approx(0.2)
    assert R.settling_band(1.0) == pytest.approx(0.1)


def test_envelope_decimation_keeps_the_extremes():
    n = 600_001                         # a 10-minute 1 kHz run
    t = np.arange(n) / 1000.0
    rng = np.random.default_rng(1)
    y = np.where(np.arange(n) % 2 == 0, 1.0, -1.0) * (2 + np.sin(t)) + 0.01 * rng.standard_normal(n)
    y[123_456] = 9.0                    # one spike must survive
    td, yd = R.envelope(t, y, 20_000)
    assert td.size <= 20_000
    assert np.all(np.diff(td) >= 0)
    assert yd.max() == y.max() == 9.0
    assert yd.min() == y.min()
    # the chattering band is kept everywhere: the decimated line still spans +-(2 + sin t)
    chunks = np.array_split(np.arange(td.size), 50)
    for idx in chunks:
        assert yd[idx].max() > 0.9 and yd[idx].min() < -0.9
    short_t, short_y = R.envelope(t[:100], y[:100], 20_000)
    assert np.array_equal(short_y, y[:100])


# ------------------------------------------------------------------------------------
# Errors and refusal to overwrite (command line)
# ------------------------------------------------------------------------------------
def _bag_without_truth(path):
    result = simulate(loop__duration=0.2)
    with bagio.BagWriter(path, run_parameters=result.params) as bag:
        for k, t in enumerate(result.measurement["t"]):
            stamp = k * 1_000_000
            m = result.measurement
            bag.write_joint_state(topics.MEASUREMENT, stamp, topics.MEASUREMENT_NAMES,
                                  (m["theta_u"][k], m["theta_r"][k], m["web_length"][k]),
                                  (m["omega_u"][k], m["omega_r"][k], m["line_speed"][k]),
                                  (m["torque_u"][k], m["torque_r"][k], m["tension"][k]))
            bag.write_joint_state(topics.COMMAND, stamp, topics.COMMAND_NAMES,
                                  effort=(result.control["torque_u"][k],
                                          result.control["torque_r"][k]))
            bag.write_joint_state(topics.ESTIMATE, stamp, ESTIMATE_LABELS,
                                  effort=[result.estimate[c][k] for c in ESTIMATE_LABELS])
            bag.write_joint_state(topics.INTERNALS, stamp, INTERNAL_LABELS,
                                  effort=[result.control[c][k] for c in INTERNAL_LABELS])
    return path


def test_bag_missing_truth_exits_2_naming_topic_and_bag(tmp_path, ros_env):
    bag = _bag_without_truth(str(tmp_path / "no_truth"))
    out = tmp_path / "out"
    proc = _cli([bag, "--output", out], ros_env)
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip()
    assert "/r2r/truth" in err and bag in err
    assert "Traceback" not in proc.stderr and len(err.splitlines()) == 1, err
    assert not out.exists() or not any(out.iterdir())


def test_truncated_bags_exit_2_with_the_bag_path(tmp_path, ros_env):
    no_meta = write_result_bag(simulate(loop__duration=0.3), str(tmp_path / "no_meta"))
    os.remove(os.path.join(no_meta, "metadata.yaml"))
    cut = write_result_bag(simulate(loop__duration=0.3), str(tmp_path / "cut"))
    mcap = [f for f in os.listdir(cut) if f.endswith(".mcap")][0]
    path = os.path.join(cut, mcap)
    with open(path, "r+b") as fh:
        fh.truncate(os.path.getsize(path) // 2)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("not a bag")
    for bag in (no_meta, cut, str(foreign), str(tmp_path / "does_not_exist")):
        proc = _cli([bag, "--output", tmp_path / f"out_{os.path.basename(bag)}"], ros_env)
        assert proc.returncode == 2, (bag, proc.stderr)
        assert bag in proc.stderr, proc.stderr
        assert "Traceback" not in proc.stderr, proc.stderr


def test_refuses_a_non_empty_output_folder(tmp_path, ros_env):
    bag = write_result_bag(simulate(loop__duration=0.3), str(tmp_path / "run"))
    out = tmp_path / "out"
    out.mkdir()
    keep = out / "notes.md"
    keep.write_text("mine")
    proc = _cli([bag, "--output", out], ros_env)
    assert proc.returncode == 2
    assert "not empty" in proc.stderr and "--force" in proc.stderr
    assert sorted(os.listdir(out)) == ["notes.md"] and keep.read_text() == "mine"
    # the function refuses to overwrite its own files, and writes next to others
    R.report([bag], str(out), figures=False, log=None)
    assert (out / "metrics.json").is_file() and keep.read_text() == "mine"
    with pytest.raises(FileExistsError, match="metrics"):
        R.report([bag], str(out), figures=False, log=None)
    R.report([bag], str(out), figures=False, force=True, log=None)
    with pytest.raises(ValueError, match="labels"):
        R.report([bag], str(tmp_path / "x"), labels=["a", "b"], log=None)
