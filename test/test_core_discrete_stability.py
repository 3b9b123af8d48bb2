"""Discrete-time stability of the sampled loop (issue 11, docs/discrete_stability.md).

Refused: rates and gains for which the sampled loop is unstable. The message names the
parameters, their values, the bound and the rate.

The bounds are real, not arbitrary: for each one, ``simulate()`` (with the check
bypassed) is run just inside the bound, where the loop tracks, and just past the derived
stability limit, where it loses the set point (torques clipped, a surface 30 to 5000 times
larger than inside; ``-s`` prints them). The refusal sits at 0.95 of the derived SMC
limit and 0.85 of the fuzzy one (the margins of the doc), and at the PI model's own limit.

Small-signal runs start at the set point (plant.initial_tension 50 N), with RK4 substeps
of at most 0.5 ms, so the plant is the continuous one. Judged on the last second of 3 s.
"""
import glob
import math
import os

import numpy as np
import pytest

from r2r_control.core import parameters as P
from r2r_control.core.simulation import simulate

HERE = os.path.dirname(os.path.abspath(__file__))
CONFIG = os.path.join(HERE, "..", "config")
DOC = "docs/discrete_stability.md"
LINEAR = {f"controller.k_{c}1": 0.0 for c in "Tur"}     # reaching law s' = -k2 s only


def errors_of(**overrides):
    with pytest.raises(P.ParameterError) as err:
        P.validate({**P.defaults(), **overrides})
    return err.value.errors


def late(result, seconds=1.0):
    """Largest |S_T|, |S_u|, |S_r| over the last ``seconds`` and whether a torque was
    clipped there."""
    t, c = result.t, result.control
    sel = t >= t[-1] - seconds
    clipped = bool(np.any(np.abs(c["torque_u_unclipped"][sel]) > 20.0)
                   or np.any(np.abs(c["torque_r_unclipped"][sel]) > 20.0))
    return {k: float(np.max(np.abs(c[k][sel]))) for k in ("S_T", "S_u", "S_r")}, clipped


def run(monkeypatch, accepted, rate, duration=3.0, **params):
    """simulate() at ``rate`` from the set point; ``accepted`` says what the check must do
    (refused runs are simulated with the check bypassed)."""
    flat = {**P.defaults(), "observer.type": "none", "controller.switching": "saturation",
            "loop.rate_hz": float(rate), "loop.duration": duration,
            "plant.initial_tension": 50.0,
            "plant.substeps": max(1, int(math.ceil(2000.0 / rate))), **params}
    if accepted:
        P.validate(flat)
    else:
        with pytest.raises(P.ParameterError) as err:
            P.validate(flat)
        assert all(DOC in e for e in err.value.errors if "loop.rate_hz" in e), err.value
        monkeypatch.setattr(P, "discrete_stability", lambda params: [])
    try:
        result = simulate(flat)
    finally:
        monkeypatch.undo()
    assert result.end_reason is None
    return result


def assert_tracks(result):
    s, clipped = late(result)
    assert not clipped and s["S_T"] < 0.05 and s["S_u"] < 5e-3 and s["S_r"] < 0.02, s


def assert_diverges(result, inside):
    """Torques clipped, and a surface at least 5 times (measured 33-5200) larger."""
    s, clipped = late(result)
    s_in, _ = late(inside)
    worst = max(s[k] / s_in[k] for k in s)
    print(f"outside the bound: {s}, {worst:.3g} x the inside run")
    assert clipped, s
    assert worst > 5.0, (s, s_in)


# ---------------------------------------------------------------------------------------
# Refusals and their messages
# ---------------------------------------------------------------------------------------

def test_issue_11_one_hertz_smc_sat_is_refused_with_the_bound():
    """The reported case: SMC-sat at 1 Hz went to 689 rad/s in one sample and was OK."""
    flat = P.load_parameter_files([os.path.join(CONFIG, "paper_scenario.yaml"),
                                   os.path.join(CONFIG, "paper_smc_sat.yaml")])
    with pytest.raises(P.ParameterError) as err:
        P.validate({**flat, "loop.rate_hz": 1.0})
    text = str(err.value)
    print(text)
    cascade = next(e for e in err.value.errors if "tension/unwinder cascade" in e)
    for needle in ("loop.rate_hz = 1 Hz is too slow",
                   "controller.k_T2 + controller.k_T1 / controller.boundary_layer.tension "
                   "= 100 + 5/0.05 = 200 1/s", "controller.k_u2", "= 200 1/s",
                   "(k_T + k_u) / rate < 1.9", "here 400", "raise loop.rate_hz above 210.6 Hz",
                   DOC):
        assert needle in cascade, cascade
    rewinder = next(e for e in err.value.errors if "rewinder speed loop" in e)
    assert "k_r / rate < 1.9" in rewinder and "above 105.3 Hz" in rewinder, rewinder
    with pytest.raises(P.ParameterError):
        simulate(flat, loop__rate_hz=1.0)


def test_huge_gains_at_1khz_are_refused():
    errs = errors_of(**{"controller.k_T2": 2000.0})
    assert len(errs) == 1 and "loop.rate_hz = 1000 Hz" in errs[0], errs
    assert "2000 + 5/0.05 = 2100 1/s" in errs[0] and "here 2.3" in errs[0], errs[0]
    assert "above 1211 Hz" in errs[0], errs[0]
    errs = errors_of(**{"controller.k_r2": 1e4, "controller.switching": "sign"})
    assert "controller.k_r2 = 10000 1/s (switching 'sign')" in errs[0], errs
    assert "here 10" in errs[0] and "above 5264 Hz" in errs[0], errs
    # a narrow boundary layer is a high gain too: 5/0.001 = 5000 1/s
    errs = errors_of(**{"controller.boundary_layer.unwinder": 0.001})
    assert "100 + 5/0.001 = 5100 1/s" in errs[0], errs


def test_pi_at_low_rate_is_refused():
    errs = errors_of(**{"controller.type": "pi", "observer.type": "none",
                        "loop.rate_hz": 50.0})
    assert len(errs) == 1, errs
    for needle in ("loop.rate_hz = 50 Hz is too slow for the PI baseline",
                   "controller.pi.kp_tension = 100 1/s", "controller.pi.ki_speed = 2500 1/s^2",
                   "tension/unwinder cascade has spectral radius 1.325 (stable needs < 1)",
                   "raise loop.rate_hz above 86.4 Hz", DOC):
        assert needle in errs[0], errs[0]
    # the rewinder speed PI on its own: double pole 1 - h kp/2, so h kp < 4
    errs = errors_of(**{"controller.type": "pi", "observer.type": "none",
                        "loop.rate_hz": 20.0})
    assert any("rewinder speed loop has spectral radius 1.5 " in e and "above 25 Hz" in e
               for e in errs), errs
    # a speed loop slower than a third of the tension loop is unstable at any rate
    errs = errors_of(**{"controller.type": "pi", "controller.pi.kp_speed": 25.0,
                        "controller.pi.ki_speed": 156.25})
    assert "unstable at any loop.rate_hz" in errs[0] and "kp_speed = 25" in errs[0], errs
    # the SMC gains are not checked when the PI runs, and vice versa
    P.validate({**P.defaults(), "controller.type": "pi", "controller.k_T2": 1e5})
    P.validate({**P.defaults(), "controller.pi.kp_tension": 1e5})


def test_fuzzy_sigma_is_refused_with_the_bound():
    errs = errors_of(**{"observer.type": "fuzzy", "observer.fuzzy.sigma_tension": 1e5})
    assert len(errs) == 1, errs
    for needle in ("observer.fuzzy.sigma_tension = 100000 1/s^2 is too high for "
                   "loop.rate_hz = 1000 Hz with controller.k_T2 = 100 1/s",
                   "sigma / rate < 0.85 k_T2 = 85 1/s", "here 100 1/s",
                   "lower it below 8.5e+04 1/s^2 or raise loop.rate_hz above 1177 Hz", DOC):
        assert needle in errs[0], errs[0]
    # the paper's fuzzy run needs 588 Hz; unused estimates are not checked
    assert len(errors_of(**{"observer.type": "fuzzy", "loop.rate_hz": 500.0})) == 3
    P.validate({**P.defaults(), "observer.type": "fuzzy", "loop.rate_hz": 600.0})
    P.validate({**P.defaults(), "observer.type": "fuzzy", "loop.rate_hz": 500.0,
                "controller.use_observer": False})
    P.validate({**P.defaults(), "observer.type": "hgdob", "observer.fuzzy.sigma_tension": 1e9})


def test_observer_node_alone_gets_the_gain_free_bound():
    """The observer node does not declare the controller gains: sigma h^2 < 1.615."""
    table = {p.name for p in P.node_table("observer")}
    assert "controller.k_T2" not in table
    flat = {k: v for k, v in P.defaults().items() if k in table}
    flat["observer.type"] = "fuzzy"
    assert P.cross_check(flat) == []
    flat["observer.fuzzy.sigma_unwinder"] = 1e7
    errs = P.cross_check(flat)
    assert len(errs) == 1 and "sigma / rate^2 < 1.615 (here 10)" in errs[0], errs
    assert "above 2489 Hz" in errs[0] and DOC in errs[0], errs


def test_every_shipped_configuration_is_accepted():
    """config/paper_*.yaml on every scenario file, and every scenario alone."""
    base = os.path.join(CONFIG, "paper_scenario.yaml")
    overlays = sorted(glob.glob(os.path.join(CONFIG, "paper_*.yaml")))
    scenarios = sorted(glob.glob(os.path.join(CONFIG, "scenario_*.yaml")))
    assert len(overlays) >= 5 and len(scenarios) >= 5
    for scenario in [None] + scenarios:
        for overlay in [None] + overlays:
            files = [base] + [f for f in (scenario, overlay) if f]
            P.load_parameter_files(files)
    P.validate(P.defaults())
    P.load_parameter_files([os.path.join(CONFIG, "template.yaml")])


def test_cross_check_of_a_partial_table_skips_what_is_missing():
    assert P.discrete_stability({"loop.rate_hz": 1.0}) == []
    assert P.discrete_stability({"controller.k_T2": 1e6}) == []


# ---------------------------------------------------------------------------------------
# The bounds are real: simulate() just inside (accepted, tracks) and just past the derived
# limit (refused, loses the set point)
# ---------------------------------------------------------------------------------------

def test_cascade_bound_is_real_at_100_hz(monkeypatch):
    """k_T = k_u = k_r = 100 1/s (no switching term): derived limit 100 Hz, refused from
    105.3 Hz down; measured limit 98 Hz."""
    inside = run(monkeypatch, True, 106.0, **LINEAR)        # (k_T + k_u) / rate = 1.89
    assert_tracks(inside)
    outside = run(monkeypatch, False, 97.0, **LINEAR)       # 2.06, 3 % past the limit
    assert_diverges(outside, inside)


def test_cascade_bound_is_real_for_the_paper_smc_sat(monkeypatch):
    """Paper gains with saturation, k = 200 1/s: derived limit 200 Hz, refused from
    210.6 Hz down; measured limit 197 Hz. Also from the paper's 40 N start."""
    inside = run(monkeypatch, True, 212.0)
    assert_tracks(inside)
    outside = run(monkeypatch, False, 194.0)
    assert_diverges(outside, inside)
    start = {"plant.initial_tension": 40.0}
    assert_tracks(run(monkeypatch, True, 212.0, **start))
    assert_diverges(run(monkeypatch, False, 194.0, **start), inside)


def test_cascade_bound_is_real_for_gains_scaled_up_at_1khz(monkeypatch):
    """k_*2 = 940 1/s (accepted: (k_T + k_u) / rate = 1.88) and 1030 1/s (2.06) at 1 kHz,
    no switching term; measured limit 1004 1/s."""
    def gains(s):
        return {**LINEAR, **{f"controller.k_{c}2": 100.0 * s for c in "Tur"}}
    inside = run(monkeypatch, True, 1000.0, **gains(9.4))
    assert_tracks(inside)
    outside = run(monkeypatch, False, 1000.0, **gains(10.3))
    assert_diverges(outside, inside)


def test_rewinder_bound_is_real(monkeypatch):
    """k_r alone (the cascade at 120 Hz is well inside): limit h k_r < 2."""
    inside = run(monkeypatch, True, 120.0, **{**LINEAR, "controller.k_r2": 225.0})   # 1.875
    assert_tracks(inside)
    outside = run(monkeypatch, False, 120.0, **{**LINEAR, "controller.k_r2": 247.0})  # 2.06
    assert_diverges(outside, inside)


def test_pi_bound_is_real(monkeypatch):
    """PI defaults: the model's limit is 86.4 Hz (refused below), measured 70.6 Hz; the
    model is conservative, so the refused side is shown at 60 Hz."""
    pi = {"controller.type": "pi"}
    inside = run(monkeypatch, True, 90.0, **pi)
    assert_tracks(inside)
    outside = run(monkeypatch, False, 60.0, **pi)
    assert_diverges(outside, inside)


def test_fuzzy_bound_is_real(monkeypatch):
    """Tension channel at 1 kHz without the switching term (k = k_T2 = 100 1/s): accepted
    up to 0.85 k_T2 rate = 8.5e4, the loop fails from 0.9e5 (measured)."""
    fuzzy = {**LINEAR, "observer.type": "fuzzy"}
    inside = run(monkeypatch, True, 1000.0, **{**fuzzy, "observer.fuzzy.sigma_tension": 8.4e4})
    assert_tracks(inside)
    outside = run(monkeypatch, False, 1000.0,
                  **{**fuzzy, "observer.fuzzy.sigma_tension": 1.05e5})
    assert_diverges(outside, inside)
