"""The PI baseline and the scenarios beyond Section 5 (config/scenario_*.yaml)."""

import os

import numpy as np
import pytest

from r2r_control.core import parameters as P
from r2r_control.core.controllers import PIController
from r2r_control.core.simulation import simulate

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def cfg(*names, **extra):
    files = [os.path.join(ROOT, "config", n) for n in ("paper_scenario.yaml",) + names]
    return {**P.load_parameter_files(files), **extra}


@pytest.fixture(scope="module")
def paper_runs():
    return {name: simulate(cfg(f"paper_{name}.yaml")) for name in ("smc_sat", "hgdob", "pi")}


def test_pi_baseline_tracks_and_is_beaten_by_the_observers(paper_runs):
    pi, sat, hg = (paper_runs[k].summary for k in ("pi", "smc_sat", "hgdob"))
    print(f"\nPI tension RMS {pi['tension_rms']:.3e} N = "
          f"{pi['tension_rms'] / sat['tension_rms']:.3f}"
          f" x SMC-sat; HGDOB = {hg['tension_rms'] / pi['tension_rms']:.4f} x PI")
    assert paper_runs["pi"].end_reason is None
    assert pi["tension_rms"] < 0.02 and pi["line_speed_rms"] < 1e-3   # a working baseline
    # integral action beats SMC with a boundary layer on a slow sinusoid ...
    assert pi["tension_rms"] < sat["tension_rms"]
    # ... and SMC + HGDOB beats the PI by more than an order of magnitude
    assert hg["tension_rms"] < 0.1 * pi["tension_rms"]
    assert hg["line_speed_rms"] < 0.1 * pi["line_speed_rms"]


def test_pi_anti_windup_freezes_the_integrators_while_saturated():
    p = P.validate({**cfg("paper_pi.yaml"), "unwinder.torque_limit": 5.2})
    ctl = PIController.from_flat(p)
    r = simulate(p, loop__duration=2.0)
    assert r.end_reason is None and np.all(np.isfinite(r.control["torque_u"]))
    saturated = np.abs(r.control["torque_u_unclipped"]) > 5.2
    assert saturated.any()                          # the limit was really hit
    assert np.all(np.abs(r.control["torque_u"]) <= 5.2 + 1e-12)
    # the controller object itself: integrators do not move during a saturated call
    m = __import__("r2r_control.core.plant", fromlist=["Plant"])
    plant = m.Plant(m.PlantConfig.from_flat({**p, "plant.initial_tension": 5.0}))
    before = (ctl._i_T, ctl._i_u)
    out = ctl.compute(plant.measure())
    assert abs(out.torque_u_unclipped) > 5.2 and (ctl._i_T, ctl._i_u) == before


@pytest.mark.parametrize("scenario", ["tension_step", "speed_ramp", "noise", "mismatch",
                                      "near_core"])
@pytest.mark.parametrize("run", ["smc_sat", "hgdob", "fuzzy", "pi"])
def test_every_scenario_runs_bounded_for_every_controller(scenario, run):
    r = simulate(cfg(f"scenario_{scenario}.yaml", f"paper_{run}.yaml"))
    assert r.end_reason is None
    T = r.truth["tension"][r.t >= 0.5]
    assert np.all(np.isfinite(T)) and 30.0 < T.min() and T.max() < 75.0


def test_tension_step_is_followed():
    r = simulate(cfg("scenario_tension_step.yaml", "paper_hgdob.yaml"))
    t, T = r.t, r.truth["tension"]
    assert abs(T[np.searchsorted(t, 6.9)] - 60.0) < 0.01      # settled on the new set point
    assert abs(T[-1] - 50.0) < 0.01                            # and back


def test_speed_ramp_is_followed():
    r = simulate(cfg("scenario_speed_ramp.yaml", "paper_hgdob.yaml"))
    v = r.truth["omega_r"] * r.truth["r_r"]
    assert abs(v[np.searchsorted(r.t, 3.0)] - 1.5) < 1e-3      # half way up the ramp
    assert abs(v[np.searchsorted(r.t, 5.0)] - 2.0) < 1e-3
    assert r.summary["tension_rms"] < 1e-3                     # tension held during ramps


def test_near_core_ends_at_the_predicted_time():
    r = simulate(cfg("scenario_near_core.yaml", "paper_hgdob.yaml"), loop__duration=12.0)
    assert r.end_reason and "core" in r.end_reason
    # r^2 = R0^2 - a v t / pi reaches Rc^2 at pi (R0^2 - Rc^2) / (a v)
    predicted = np.pi * (0.042 ** 2 - 0.04 ** 2) / (50e-6 * 1.0)
    assert abs(r.t[-1] - predicted) < 0.05


def test_noise_exact_discretisation_beats_naive_euler_at_eps_equal_h():
    """Remark 1 in discrete time: at eps = h explicit Euler is a pure one-step
    differentiator (alpha = 0) and passes the load-cell noise straight into the control;
    the exact form still low-passes it (alpha = 1/e).  Measured: 3.3e-2 vs 6.1e-2 N."""
    base = cfg("scenario_noise.yaml", "paper_hgdob.yaml")
    exact = simulate(base).summary
    euler = simulate({**base, "observer.hgdob.discretization": "euler"}).summary
    print(f"\nnoise: tension RMS exact {exact['tension_rms']:.3e} N, euler "
          f"{euler['tension_rms']:.3e} N")
    assert exact["tension_rms"] < 0.75 * euler["tension_rms"]
    assert exact["torque_u_tv"] < 0.75 * euler["torque_u_tv"]
