"""Closed-loop claims of Dang et al. (2021), Section 5, on the in-process simulation.

Paper scenario (defaults): 10 s at 1 kHz, T_d = 50 N from T0 = 40 N, v = 1 m/s,
d_T = 0.9 sin 3t, d_u = 0.3 sin 3t, d_r = 0.6 sin 3t; summary metrics use t >= 0.5 s.

Claims checked: every supported combination stays bounded; compensation (HGDOB,
fuzzy) cuts the tension and line-speed RMS errors well below those of SMC with a
boundary layer (the paper's baseline); sgn chatters; the result survives a +-20 %
inertia and +50 % friction mismatch; the baseline is a working controller; a set-point
step is tracked.  Run with ``-s`` to see the ratios.
"""
import math

import numpy as np
import pytest

from r2r_control.core.simulation import simulate

T_REF = 50.0
TORQUE_LIMIT = 20.0
COMBINATIONS = [("none", "saturation"), ("hgdob", "saturation"), ("fuzzy", "saturation"),
                ("none", "sign"), ("hgdob", "sign")]


def run(observer, switching, **kw):
    return simulate(observer__type=observer, controller__switching=switching, **kw)


@pytest.fixture(scope="module")
def paper_runs():
    return {combo: run(*combo) for combo in COMBINATIONS}


def ratios(runs, baseline=("none", "saturation")):
    base = runs[baseline].summary
    return {combo: (r.summary["tension_rms"] / base["tension_rms"],
                    r.summary["line_speed_rms"] / base["line_speed_rms"])
            for combo, r in runs.items() if combo != baseline}


# ---------------------------------------------------------------------------------------
# 1. bounded
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("combo", COMBINATIONS, ids=["-".join(c) for c in COMBINATIONS])
def test_every_combination_stays_bounded(paper_runs, combo):
    r = paper_runs[combo]
    assert r.end_reason is None
    assert r.t[-1] == pytest.approx(10.0)
    assert len(r.t) == 10001
    for group in (r.measurement, r.truth, r.estimate, r.control):
        for name, values in group.items():
            assert np.all(np.isfinite(values)), f"{combo} {name}"
    for roll in ("u", "r"):
        assert np.max(np.abs(r.control[f"torque_{roll}"])) <= TORQUE_LIMIT
        assert np.max(np.abs(r.measurement[f"torque_{roll}"])) <= TORQUE_LIMIT
    T = r.truth["tension"]
    assert np.all(T >= 0.0) and np.all(T <= 2 * T_REF)
    # after the start-up transient the set point is held to well within 1 N
    assert np.max(np.abs(T[r.t >= 0.5] - T_REF)) < 1.0
    line_speed = r.truth["omega_r"] * r.truth["r_r"]
    assert np.max(np.abs(line_speed - 1.0)) < 0.05


# ---------------------------------------------------------------------------------------
# 2. compensation beats the SMC-sat baseline
# ---------------------------------------------------------------------------------------

LIMITS = {("hgdob", "saturation"): 1 / 10, ("fuzzy", "saturation"): 1 / 3}


def check_ratios(runs, label):
    rs = ratios(runs)
    base = runs[("none", "saturation")].summary
    print(f"\n[{label}] SMC-sat baseline: tension RMS {base['tension_rms']:.3e} N, "
          f"line speed RMS {base['line_speed_rms']:.3e} m/s")
    for combo, limit in LIMITS.items():
        t_ratio, v_ratio = rs[combo]
        print(f"[{label}] {combo[0]}+{combo[1]}: tension ratio {t_ratio:.4f}, "
              f"line speed ratio {v_ratio:.4f} (limit {limit:.3f})")
        assert t_ratio <= limit, combo
        assert v_ratio <= limit, combo


def test_compensation_cuts_tracking_errors(paper_runs):
    check_ratios(paper_runs, "paper scenario")


# ---------------------------------------------------------------------------------------
# 3. sgn chatters
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("observer", ["none", "hgdob"])
def test_sign_chatters_more_than_saturation(paper_runs, observer):
    sat = paper_runs[(observer, "saturation")].summary
    sgn = paper_runs[(observer, "sign")].summary
    for roll in ("u", "r"):
        factor = sgn[f"torque_{roll}_tv"] / sat[f"torque_{roll}_tv"]
        print(f"\n{observer}: torque_{roll} total variation sign/saturation = {factor:.0f} "
              f"({sgn[f'torque_{roll}_tv']:.0f} vs {sat[f'torque_{roll}_tv']:.2f} N m/s)")
        assert factor >= 100.0
    # the smooth torque of the boundary-layer law: the steady torques change by only a
    # few N m over the run (r_u T, r_r T plus the disturbance terms J d ~ 0.5 N m)
    assert sat["torque_u_tv"] < 5.0 and sat["torque_r_tv"] < 5.0


# ---------------------------------------------------------------------------------------
# 4. plant/model mismatch
# ---------------------------------------------------------------------------------------

MISMATCHES = [(1.25, 1.5), (0.8, 1.5)]


@pytest.mark.parametrize("inertia_scale, friction_scale", MISMATCHES)
def test_compensation_survives_mismatch(inertia_scale, friction_scale):
    kw = dict(plant__mismatch__inertia_scale=inertia_scale,
              plant__mismatch__friction_scale=friction_scale, loop__duration=5.0)
    runs = {combo: run(*combo, **kw) for combo in
            [("none", "saturation"), ("hgdob", "saturation"), ("fuzzy", "saturation")]}
    for combo, r in runs.items():
        assert r.end_reason is None, combo
        assert all(np.all(np.isfinite(v)) for v in r.truth.values())
        T = r.truth["tension"]
        assert np.all(T >= 0.0) and np.all(T <= 2 * T_REF)
        assert np.max(np.abs(r.control["torque_u"])) <= TORQUE_LIMIT
    # the mismatch really changes the plant: the lumped d_u is no longer the injected one
    tr = runs[("hgdob", "saturation")].truth
    assert np.max(np.abs(tr["d_u"] - tr["ext_u"])) > 0.01
    check_ratios(runs, f"J0 x{inertia_scale}, b x{friction_scale}")


# ---------------------------------------------------------------------------------------
# 5. the baseline is a fair, working controller
# ---------------------------------------------------------------------------------------

def test_baseline_tracks_set_point(paper_runs):
    base = paper_runs[("none", "saturation")].summary
    hg = paper_runs[("hgdob", "saturation")].summary
    assert base["tension_rms"] < 0.1
    assert base["line_speed_rms"] < 1e-3
    assert base["tension_rms"] > 10 * hg["tension_rms"]


def test_baseline_error_is_caused_by_the_disturbances():
    """Without disturbances SMC-sat tracks essentially exactly (measured 2.5e-7 N), so
    its steady error in the paper scenario is the disturbance response, not a defect."""
    kw = {f"disturbance__{ch}__amplitude": 0.0 for ch in ("tension", "unwinder", "rewinder")}
    r = run("none", "saturation", loop__duration=3.0, **kw)
    assert r.summary["tension_rms"] < 1e-5
    assert r.summary["line_speed_rms"] < 1e-7


def test_paper_disturbances_partly_cancel_for_the_baseline():
    """r_u d_u = 0.1 * 0.3 = r_r d_r = 0.05 * 0.6: the paper's in-phase d_u and d_r move
    both web ends alike, so their effects on the tension, c1 S_u + c3 S_r ~
    (E S / L)(-r_u d_u + r_r d_r) / K, cancel.  With d_u in anti-phase the baseline's
    tension error is an order of magnitude larger (measured 0.24 N vs 7.7e-3 N) while
    compensation keeps it small: the ratios above are not an artefact of that choice."""
    kw = dict(disturbance__unwinder__phase=math.pi, loop__duration=5.0)
    runs = {combo: run(*combo, **kw) for combo in
            [("none", "saturation"), ("hgdob", "saturation"), ("fuzzy", "saturation")]}
    base = runs[("none", "saturation")].summary["tension_rms"]
    assert base > 0.05
    check_ratios(runs, "d_u in anti-phase")


# ---------------------------------------------------------------------------------------
# 6. set-point step
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("observer, bound", [("hgdob", 0.05), ("fuzzy", 0.05),
                                             ("none", 0.05)])
def test_tension_set_point_step_is_tracked(observer, bound):
    r = run(observer, "saturation", loop__duration=5.0,
            setpoint__tension__times=[0.0, 2.0, 2.1],
            setpoint__tension__values=[50.0, 50.0, 60.0])
    assert r.end_reason is None
    t, T, ref = r.t, r.truth["tension"], r.control["tension_ref"]
    # the reference is the ramp 50 -> 60 N over 2.0-2.1 s
    assert ref[np.searchsorted(t, 2.05)] == pytest.approx(55.0, abs=0.01)
    assert np.all(ref[t >= 2.1] == 60.0)
    err = np.abs(T - ref)
    print(f"\n{observer}: set-point step, max |T - T_d| for t >= 3 s = {err[t >= 3.0].max():.2e} N")
    assert err[t >= 3.0].max() < bound
    assert np.mean(T[t >= 3.0]) == pytest.approx(60.0, abs=bound)
    assert T.max() < 61.0                                   # no large overshoot


def test_simulate_row_chunks_do_not_change_results(monkeypatch):
    """simulate() packs its rows into arrays every _CHUNK samples: a chunk of 7 gives
    exactly the series of the default chunk (values, order and length)."""
    from r2r_control.core import simulation

    params = {"loop.duration": 0.05, "observer.type": "hgdob"}
    ref = simulation.simulate(params)
    monkeypatch.setattr(simulation, "_CHUNK", 7)
    got = simulation.simulate(params)
    for group in ("measurement", "truth", "estimate", "control"):
        a, b = getattr(ref, group), getattr(got, group)
        assert a.keys() == b.keys()
        for key in a:
            assert len(a[key]) == 51
            np.testing.assert_array_equal(a[key], b[key])
