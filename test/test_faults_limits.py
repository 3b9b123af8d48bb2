"""Fault injection, actuator limits: a drive too weak for the set point, in closed loop
with the fuzzy observer (in process).

Scenario: unwinder torque limit 6 N m (the paper scenario needs ~5 N m at 50 N), tension
set point stepped 50 -> 70 N at t = 1-1.2 s (needs ~7 N m: the unwinder saturates for
most of the step) and back to 50 N at t = 3-3.2 s.  With the anti-windup of the fuzzy
observer (adaptation of the tension and unwinder rules frozen while the unwinder drive is
saturated) the weights stay small and tracking is back to the unsaturated accuracy as
soon as the drive leaves its limit; the same loop with the saturation flags withheld
from the observer (anti-windup off, done here in the test, the core is unchanged) winds
the unwinder weights up to their projection bound and leaves a tension error of about a
newton after the saturation.
"""

import os
import sys

import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "helpers"))
sys.path.insert(0, os.path.join(HERE, "..", "src", "r2r_control"))

from r2r_control.core import parameters as P  # noqa: E402
from r2r_control.core.controllers import CascadedSMC  # noqa: E402
from r2r_control.core.observers import Surfaces, make_observer  # noqa: E402
from r2r_control.core.plant import Plant, PlantConfig  # noqa: E402
from r2r_control.core.simulation import simulate  # noqa: E402

from faults_stack import FUZZY  # noqa: E402

LIMIT = 6.0
SCENARIO = {"unwinder.torque_limit": LIMIT, "loop.duration": 5.0,
            "setpoint.tension.times": [0.0, 1.0, 1.2, 3.0, 3.2],
            "setpoint.tension.values": [50.0, 50.0, 70.0, 70.0, 50.0]}
AFTER = 3.5     # s: the drive is out of saturation (and the set point back at 50 N)


def params():
    return P.validate({**P.load_parameter_files(FUZZY), **SCENARIO})


def closed_loop(flat, anti_windup=True):
    """``core.simulation.simulate``'s loop, with access to the observer's weights and the
    option of withholding the saturation flags from the observer."""
    plant = Plant(PlantConfig.from_flat(flat))
    obs = make_observer(flat)
    ctl = CascadedSMC.from_flat(flat)
    n = int(round(flat["loop.duration"] * flat["loop.rate_hz"]))
    surfaces = None
    rows, wmax, frozen_moves, saturated = [], [], 0, 0
    m = plant.measure()
    for k in range(n + 1):
        before = [w.copy() for w in obs.weights]
        est = obs.update(m, surfaces)
        if surfaces is not None and surfaces.saturated_u:
            # tension and unwinder rules must not move while the unwinder is saturated
            frozen_moves += sum(not np.array_equal(a, b) for a, b in zip(before[:2],
                                                                          obs.weights[:2]))
        out = ctl.compute(m, est)
        rows.append((m.t, m.tension, out.tension_ref, *est))
        wmax.append([float(np.abs(w).max()) for w in obs.weights])
        sat_u = abs(out.torque_u_unclipped) > ctl.torque_limits[0]
        sat_r = abs(out.torque_r_unclipped) > ctl.torque_limits[1]
        saturated += sat_u
        surfaces = Surfaces(out.S_T, out.S_u, out.S_r, sat_u and anti_windup,
                            sat_r and anti_windup)
        if k == n or plant.step(out.torque_u, out.torque_r):
            break
        m = plant.measure()
    a = np.array(rows)
    return {"t": a[:, 0], "tension": a[:, 1], "ref": a[:, 2], "est": a[:, 3:6],
            "wmax": np.array(wmax), "frozen_moves": frozen_moves, "saturated": saturated,
            "bounds": np.array(obs.bounds)}


@pytest.fixture(scope="module")
def runs():
    flat = params()
    return {"sim": simulate(flat), "aw": closed_loop(flat, True),
            "no_aw": closed_loop(flat, False)}


def test_scenario_saturates_the_drive(runs):
    r = runs["sim"]
    sat = np.abs(r.control["torque_u_unclipped"]) > LIMIT
    assert sat.sum() > 1000, sat.sum()                  # > 1 s of the 5 s run
    assert np.all(np.abs(r.control["torque_u"]) <= LIMIT + 1e-12)
    assert np.all(np.abs(r.measurement["torque_u"]) <= LIMIT + 1e-12)   # applied


def test_weights_within_bounds_and_run_bounded(runs):
    r = runs["sim"]
    flat = r.params
    bounds = [flat["observer.fuzzy.bound_tension"], flat["observer.fuzzy.bound_unwinder"],
              flat["observer.fuzzy.bound_rewinder"]]
    for label, bound in zip(("d_T", "d_u", "d_r"), bounds):
        # d_hat = D . Lambda with sum(Lambda) = 1: |d_hat| <= max |D_i| <= bound
        assert np.all(np.abs(r.estimate[label]) <= bound + 1e-9), label
    assert r.end_reason is None and len(r.t) == 5001
    T = r.measurement["tension"]
    assert np.all(np.isfinite(T)) and 30.0 < T.min() and T.max() < 75.0
    t = r.t
    err = T - r.control["tension_ref"]
    assert np.sqrt(np.mean(err[t > AFTER] ** 2)) < 0.01      # tracking back after it


def test_weights_frozen_while_saturated(runs):
    aw = runs["aw"]
    assert aw["frozen_moves"] == 0
    assert np.all(aw["wmax"] <= aw["bounds"] + 1e-12)
    # the helper loop is simulate()'s loop
    np.testing.assert_array_equal(aw["tension"], runs["sim"].measurement["tension"])


def test_anti_windup_against_no_anti_windup(runs):
    aw, no = runs["aw"], runs["no_aw"]
    post = aw["t"] > AFTER
    rms = {k: float(np.sqrt(np.mean((r["tension"] - r["ref"])[post] ** 2)))
           for k, r in (("aw", aw), ("no_aw", no))}
    peak = {k: float(np.abs(r["tension"] - r["ref"])[post].max())
            for k, r in (("aw", aw), ("no_aw", no))}
    wmax_u = {k: float(r["wmax"][:, 1].max()) for k, r in (("aw", aw), ("no_aw", no))}
    print(f"unwinder limit {LIMIT} N m: saturated samples aw {aw['saturated']} / no aw "
          f"{no['saturated']}; max |D_u| aw {wmax_u['aw']:.3g} / no aw {wmax_u['no_aw']:.3g} "
          f"(bound {aw['bounds'][1]:g}); tension error after t = {AFTER} s: rms aw "
          f"{rms['aw']:.3g} N / no aw {rms['no_aw']:.3g} N, peak aw {peak['aw']:.3g} N / "
          f"no aw {peak['no_aw']:.3g} N")
    assert wmax_u["no_aw"] >= 0.99 * aw["bounds"][1] > 5 * wmax_u["aw"]   # wind-up
    assert rms["no_aw"] > 100 * rms["aw"] and peak["no_aw"] > 1.0
    assert no["saturated"] > aw["saturated"]
    assert np.all(np.isfinite(no["tension"]))
