"""Model and plant of the pure-numpy core checked against the paper's equations.

Every expected value here is derived in this file from the physical parameters with
the formulas of Dang et al. (2021), Section 2 (eqs. 1-20), written out again below
independently of ``r2r_control.core.model``:

* span (eqs. 1, 14):  L dT/dt = E S (v_r - v_u) + v_u T_in - v_r T,  S = w a
* radius (eqs. 5, 12, 20): dr_u/dt = -a v_u / (2 pi r_u), dr_r/dt = +a v_r / (2 pi r_r)
* inertia (eq. 3): J = J0 + 0.5 rho w pi (r^4 - R_c^4)
* rolls, velocity form (eqs. 15, 16):
  (J_u/r_u) dv_u/dt = r_u T - M_u - (b_u/r_u) v_u + (a w rho r_u - a J_u/(2 pi r_u^3)) v_u^2
  (J_r/r_r) dv_r/dt = -r_r T + M_r - (b_r/r_r) v_r + (a J_r/(2 pi r_r^3) - a w rho r_r) v_r^2
* c1..c11 as printed after eq. 19 (T_d in c1 is the entry tension T_in).
"""
import math

import numpy as np
import pytest

from r2r_control.core import parameters as P
from r2r_control.core.model import R2RModel, R2RParameters
from r2r_control.core.plant import Plant, PlantConfig, Truth
from r2r_control.core.simulation import simulate

CHANNELS = ("tension", "unwinder", "rewinder")


# ---------------------------------------------------------------------------------------
# Hand formulas (from the paper text, not from model.py)
# ---------------------------------------------------------------------------------------

def phys(flat, inertia_scale=1.0, friction_scale=1.0, modulus_scale=1.0):
    """Physical constants read straight from a flat parameter dict."""
    return dict(
        E=flat["web.youngs_modulus"] * modulus_scale, w=flat["web.width"],
        a=flat["web.thickness"], rho=flat["web.density"], L=flat["web.span_length"],
        T_in=flat["web.entry_tension"],
        Ru0=flat["unwinder.initial_radius"], Rr0=flat["rewinder.initial_radius"],
        Rcu=flat["unwinder.core_radius"], Rcr=flat["rewinder.core_radius"],
        Ju0=flat["unwinder.core_inertia"] * inertia_scale,
        Jr0=flat["rewinder.core_inertia"] * inertia_scale,
        bu=flat["unwinder.friction"] * friction_scale,
        br=flat["rewinder.friction"] * friction_scale)


def trapz(y, dx):
    """Trapezoid rule (np.trapz is gone in NumPy 2, np.trapezoid absent before 2.0)."""
    y = np.asarray(y, dtype=float)
    return float(dx * (y.sum() - 0.5 * (y[0] + y[-1])))


def inertia_eq3(J0, rho, w, r, Rc):
    return J0 + 0.5 * rho * w * math.pi * (r ** 4 - Rc ** 4)


def coefficients_by_hand(k, r_u, r_r):
    """c1..c11 exactly as printed after eq. 19."""
    S = k["w"] * k["a"]
    ES = k["E"] * S
    L = k["L"]
    J_u = inertia_eq3(k["Ju0"], k["rho"], k["w"], r_u, k["Rcu"])
    J_r = inertia_eq3(k["Jr0"], k["rho"], k["w"], r_r, k["Rcr"])
    awr = k["a"] * k["w"] * k["rho"]
    return dict(
        c1=r_u / L * k["T_in"] - ES * r_u / L, c2=-r_r / L, c3=ES * r_r / L,
        c4=-1.0 / J_u, c5=r_u / J_u, c6=-k["bu"] / J_u, c7=awr * r_u ** 3 / J_u,
        c8=1.0 / J_r, c9=-r_r / J_r, c10=-k["br"] / J_r, c11=-awr * r_r ** 3 / J_r,
        J_u=J_u, J_r=J_r)


def quiet_flat(**extra):
    """Validated defaults with every external disturbance switched off."""
    flat = P.defaults()
    for ch in CHANNELS:
        flat[f"disturbance.{ch}.amplitude"] = 0.0
        flat[f"disturbance.{ch}.offset"] = 0.0
    flat.update(extra)
    return P.validate(flat)


# ---------------------------------------------------------------------------------------
# 1. coefficients of eq. 19
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("r_u, r_r", [(0.1, 0.05), (0.0731, 0.0622), (0.04, 0.04)])
def test_coefficients_match_hand_computation(r_u, r_r):
    flat = P.validate(P.defaults())
    model = R2RModel(R2RParameters.from_flat(flat))
    c = model.coefficients(r_u, r_r)
    hand = coefficients_by_hand(phys(flat), r_u, r_r)
    for name, value in hand.items():
        assert getattr(c, name) == pytest.approx(value, rel=1e-13, abs=0.0), name
    assert (c.r_u, c.r_r) == (r_u, r_r)


def test_coefficients_known_numbers_at_paper_radii():
    """A few coefficients worked out on paper for the default film at R_u0, R_r0.

    E S = 2.5e9 * 0.3 * 50e-6 = 37500 N; c3 = E S r_r / L = 37500 * 0.05 / 0.3 = 6250;
    c1 = r_u (T_in - E S) / L = 0.1 * (50 - 37500) / 0.3 = -12483.33...;
    c2 = -0.05 / 0.3; at the core radius the roll inertia is the core inertia:
    c4 = -1/1.5 there.
    """
    flat = P.validate(P.defaults())
    model = R2RModel(R2RParameters.from_flat(flat))
    c = model.coefficients(0.1, 0.05)
    assert c.c3 == pytest.approx(6250.0, rel=1e-12)
    assert c.c1 == pytest.approx(0.1 * (50.0 - 37500.0) / 0.3, rel=1e-12)
    assert c.c2 == pytest.approx(-0.05 / 0.3, rel=1e-12)
    at_core = model.coefficients(0.04, 0.04)
    assert at_core.c4 == pytest.approx(-1.0 / 1.5, rel=1e-14)
    assert at_core.c8 == pytest.approx(1.0 / 1.0, rel=1e-14)


def test_radii_follow_eq20():
    flat = P.validate(P.defaults())
    model = R2RModel(R2RParameters.from_flat(flat))
    a = flat["web.thickness"]
    r_u, r_r = model.radii(123.0, 456.0)
    assert r_u == pytest.approx(0.1 - a * 123.0 / (2 * math.pi), rel=1e-14)
    assert r_r == pytest.approx(0.05 + a * 456.0 / (2 * math.pi), rel=1e-14)


# ---------------------------------------------------------------------------------------
# 2. angular form (plant) == velocity form (eqs. 14-16)
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("mismatch", [(1.0, 1.0, 1.0), (1.3, 2.0, 1.1)])
def test_angular_form_equals_velocity_form(mismatch):
    inertia_scale, friction_scale, modulus_scale = mismatch
    flat = quiet_flat(**{"plant.mismatch.inertia_scale": inertia_scale,
                         "plant.mismatch.friction_scale": friction_scale,
                         "plant.mismatch.modulus_scale": modulus_scale,
                         # large friction so the b terms are not lost in rounding
                         "unwinder.friction": 0.05, "rewinder.friction": 0.03})
    plant = Plant(PlantConfig.from_flat(flat))
    k = phys(flat, inertia_scale, friction_scale, modulus_scale)   # the TRUE plant
    ES = k["E"] * k["w"] * k["a"]
    a, w, rho, L = k["a"], k["w"], k["rho"], k["L"]
    rng = np.random.default_rng(1234)
    for _ in range(200):
        T = rng.uniform(1.0, 200.0)
        w_u, w_r = rng.uniform(0.5, 40.0, size=2)
        th_u = rng.uniform(0.0, 0.9) * (k["Ru0"] - k["Rcu"]) * 2 * math.pi / a
        th_r = rng.uniform(0.0, 5e4)
        M_u, M_r = rng.uniform(-20.0, 20.0, size=2)
        dz, dw_u, dw_r, dth_u, dth_r = plant.derivatives(rng.uniform(0, 10),
                                                         [T, w_u, w_r, th_u, th_r], M_u, M_r)
        assert (dth_u, dth_r) == (w_u, w_r)
        r_u = k["Ru0"] - a * th_u / (2 * math.pi)
        r_r = k["Rr0"] + a * th_r / (2 * math.pi)
        v_u, v_r = w_u * r_u, w_r * r_r
        J_u = inertia_eq3(k["Ju0"], rho, w, r_u, k["Rcu"])
        J_r = inertia_eq3(k["Jr0"], rho, w, r_r, k["Rcr"])
        dr_u = -a * v_u / (2 * math.pi * r_u)          # eq. 5
        dr_r = a * v_r / (2 * math.pi * r_r)           # eq. 12
        dv_u = r_u * dw_u + w_u * dr_u
        dv_r = r_r * dw_r + w_r * dr_r
        # eq. 15
        terms_u = [r_u * T, -M_u, -k["bu"] / r_u * v_u,
                   (a * w * rho * r_u - a * J_u / (2 * math.pi * r_u ** 3)) * v_u ** 2]
        assert J_u / r_u * dv_u == pytest.approx(sum(terms_u),
                                                 abs=1e-12 * sum(map(abs, terms_u)))
        # eq. 16
        terms_r = [-r_r * T, M_r, -k["br"] / r_r * v_r,
                   (a * J_r / (2 * math.pi * r_r ** 3) - a * w * rho * r_r) * v_r ** 2]
        assert J_r / r_r * dv_r == pytest.approx(sum(terms_r),
                                                 abs=1e-12 * sum(map(abs, terms_r)))
        # eq. 14
        terms_T = [ES * v_r, -ES * v_u, v_u * k["T_in"], -v_r * T]
        assert L * dz == pytest.approx(sum(terms_T), abs=1e-12 * sum(map(abs, terms_T)))


# ---------------------------------------------------------------------------------------
# 3. equilibrium
# ---------------------------------------------------------------------------------------

def test_equilibrium_speeds_and_torques_zero_every_rate():
    """At any radii, equilibrium_speeds/torques make dT/dt, dw_u/dt, dw_r/dt vanish."""
    flat = quiet_flat()
    plant = Plant(PlantConfig.from_flat(flat))
    model = plant.model
    rng = np.random.default_rng(7)
    for _ in range(50):
        T = rng.uniform(0.0, 400.0)
        v = rng.uniform(0.1, 5.0)
        th_u, th_r = rng.uniform(0, 3000), rng.uniform(0, 3000)
        w_u, w_r = model.equilibrium_speeds(T, v, th_u, th_r)
        r_u, r_r = model.radii(th_u, th_r)
        assert w_r * r_r == pytest.approx(v, rel=1e-14)
        M_u, M_r = model.equilibrium_torques(T, w_u, w_r, th_u, th_r)
        dz, dw_u, dw_r, _, _ = plant.derivatives(0.0, [T, w_u, w_r, th_u, th_r], M_u, M_r)
        assert abs(dz) < 1e-10 * 37500 * v / 0.3
        assert abs(dw_u) < 1e-12 * (abs(M_u) + r_u * T) / 1.5
        assert abs(dw_r) < 1e-12 * (abs(M_r) + r_r * T) / 1.0


def _thin_web_plant(a=1e-15, **extra):
    """A plant whose radii do not change (a -> 0) while E S stays 37500 N.

    Built without parameter validation (E would exceed its 1e12 Pa bound): with a
    vanishing thickness the equilibrium of eqs. 17-19 is an exact steady state.
    """
    flat = quiet_flat(**extra)
    scale = flat["web.thickness"] / a
    flat = dict(flat)
    flat["web.thickness"] = a
    flat["web.youngs_modulus"] = flat["web.youngs_modulus"] * scale
    return Plant(PlantConfig.from_flat(flat))


def _run_open_loop(plant, seconds, torque_offset=(0.0, 0.0)):
    steps = int(round(seconds / plant.config.period))
    T = np.empty(steps + 1)
    T[0] = plant.tension
    for k in range(steps):
        z, w_u, w_r, th_u, th_r = plant.state
        M_u, M_r = plant.model.equilibrium_torques(plant.tension, w_u, w_r, th_u, th_r)
        assert plant.step(M_u + torque_offset[0], M_r + torque_offset[1]) is None
        T[k + 1] = plant.tension
    return T


def test_steady_state_under_equilibrium_torques_stays_put():
    """Thin web (constant radii): equilibrium torques hold T0 = 40 N for 2 s to 1e-8 N,
    while a 0.01 N m (0.5 % of r_r T) unbalance on the rewinder moves it > 0.1 N
    (the rewinder gains speed until r_r dT = 0.01 N m, i.e. dT ~ 0.2 N)."""
    plant = _thin_web_plant()
    w0 = list(plant.state[1:3])
    T = _run_open_loop(plant, 2.0)
    drift = np.max(np.abs(T - 40.0))
    assert drift < 1e-8
    assert plant.state[1:3] == pytest.approx(w0, rel=1e-12)

    unbalanced = _run_open_loop(_thin_web_plant(), 2.0, torque_offset=(0.0, 0.01))
    moved = np.max(np.abs(unbalanced - 40.0))
    assert moved > 0.1
    assert drift < 1e-7 * moved


# ---------------------------------------------------------------------------------------
# 3b/4. real thickness: the radii change, so constant roll speeds are *not* a tension
#       equilibrium; the trajectory matches an independent integration of eqs. 5, 12,
#       14-16 (velocity form) and the radius/inertia follow eqs. 3-5, 11-12.
# ---------------------------------------------------------------------------------------

def _velocity_form_rhs(k, x, M_u, M_r):
    """d/dt of [T, v_u, v_r, r_u, r_r] from eqs. 5, 12, 14-16 (no slack: T > 0 here)."""
    T, v_u, v_r, r_u, r_r = x
    a, w, rho, L = k["a"], k["w"], k["rho"], k["L"]
    ES = k["E"] * w * a
    J_u = inertia_eq3(k["Ju0"], rho, w, r_u, k["Rcu"])
    J_r = inertia_eq3(k["Jr0"], rho, w, r_r, k["Rcr"])
    dT = (ES * (v_r - v_u) + v_u * k["T_in"] - v_r * T) / L
    dv_u = (r_u * T - M_u - k["bu"] / r_u * v_u
            + (a * w * rho * r_u - a * J_u / (2 * math.pi * r_u ** 3)) * v_u ** 2) * r_u / J_u
    dv_r = (-r_r * T + M_r - k["br"] / r_r * v_r
            + (a * J_r / (2 * math.pi * r_r ** 3) - a * w * rho * r_r) * v_r ** 2) * r_r / J_r
    return np.array([dT, dv_u, dv_r, -a * v_u / (2 * math.pi * r_u), a * v_r / (2 * math.pi * r_r)])


OPEN_LOOP_SECONDS = 2.0


@pytest.fixture(scope="module")
def speed_hold_run():
    """Open loop, no disturbances, real 50 um film: the torques are the equilibrium
    torques of the current state plus a small speed-hold correction, so both roll
    speeds stay at their initial values while the radii change.  Torque limits and
    break tension raised: the tension climbs (see the test)."""
    flat = quiet_flat(**{"unwinder.torque_limit": 1e3, "rewinder.torque_limit": 1e3,
                         "web.break_tension": 1e4})
    plant = Plant(PlantConfig.from_flat(flat))
    h = plant.config.period
    w0 = tuple(plant.state[1:3])
    steps = int(round(OPEN_LOOP_SECONDS / h))
    rows, torques = [plant.state[:] + [plant.truth().r_u, plant.truth().r_r,
                                       plant.truth().J_u, plant.truth().J_r]], []
    gain = 0.5 / h
    for _ in range(steps):
        z, w_u, w_r, th_u, th_r = plant.state
        M_u, M_r = plant.model.equilibrium_torques(plant.tension, w_u, w_r, th_u, th_r)
        tr = plant.truth()
        # dw_u/dt = -M_u/J_u + ... and dw_r/dt = +M_r/J_r + ...: pull the speeds back
        M_u += tr.J_u * gain * (w_u - w0[0])
        M_r -= tr.J_r * gain * (w_r - w0[1])
        assert plant.step(M_u, M_r) is None
        torques.append((M_u, M_r))
        tr = plant.truth()
        rows.append(plant.state[:] + [tr.r_u, tr.r_r, tr.J_u, tr.J_r])
    return dict(flat=flat, h=h, w0=w0, x=np.array(rows), M=np.array(torques))


def test_roll_speeds_held_constant(speed_hold_run):
    x, w0 = speed_hold_run["x"], speed_hold_run["w0"]
    assert np.max(np.abs(x[:, 1] / w0[0] - 1.0)) < 1e-5
    assert np.max(np.abs(x[:, 2] / w0[1] - 1.0)) < 1e-5


def test_radius_and_inertia_follow_eqs_3_5_12(speed_hold_run):
    flat, x, h, w0 = (speed_hold_run[k] for k in ("flat", "x", "h", "w0"))
    k = phys(flat)
    a = k["a"]
    t_end = OPEN_LOOP_SECONDS
    th_u, th_r, r_u, r_r, J_u, J_r = x[-1, 3:9]
    # eq. 20 from the angles
    assert r_u == pytest.approx(k["Ru0"] - a * th_u / (2 * math.pi), rel=1e-13)
    assert r_r == pytest.approx(k["Rr0"] + a * th_r / (2 * math.pi), rel=1e-13)
    # eqs. 5/12 integrated at constant omega: dr = -+ a omega t / (2 pi)
    du_expected = -a * w0[0] * t_end / (2 * math.pi)
    dr_expected = a * w0[1] * t_end / (2 * math.pi)
    assert r_u - k["Ru0"] == pytest.approx(du_expected, rel=1e-4)
    assert r_r - k["Rr0"] == pytest.approx(dr_expected, rel=1e-4)
    # ... and with the measured (not assumed) speeds, trapezoid integral of eqs. 5/12
    dru = -a / (2 * math.pi) * trapz(x[:, 1], dx=h)
    drr = a / (2 * math.pi) * trapz(x[:, 2], dx=h)
    assert r_u - k["Ru0"] == pytest.approx(dru, rel=1e-6)
    assert r_r - k["Rr0"] == pytest.approx(drr, rel=1e-6)
    # eq. 3 at the final radius
    assert J_u == pytest.approx(inertia_eq3(k["Ju0"], k["rho"], k["w"], r_u, k["Rcu"]), rel=1e-14)
    assert J_r == pytest.approx(inertia_eq3(k["Jr0"], k["rho"], k["w"], r_r, k["Rcr"]), rel=1e-14)
    # the unwinder loses inertia, the rewinder gains it
    assert J_u < x[0, 7] and J_r > x[0, 8]


def test_constant_roll_speeds_are_no_tension_equilibrium(speed_hold_run):
    """With a > 0, holding both roll speeds lets v_r - v_u grow at the constant rate
    q = (a/2pi)(w_u^2 + w_r^2) = 50e-6/2pi * (100 + 400) ~ 4e-3 m/s^2.  Eq. 1 is then
    (for E S >> T) a first-order lag with tau = L/v_r driven by E S q t, so
    T(t) - T0 ~ E S q (t - tau (1 - exp(-t/tau))) ~ 254 N after 2 s: constant roll
    speeds are not a steady state of the real (a > 0) plant."""
    x = speed_hold_run["x"]
    k = phys(speed_hold_run["flat"])
    w0 = speed_hold_run["w0"]
    ES = k["E"] * k["w"] * k["a"]
    q = k["a"] / (2 * math.pi) * (w0[0] ** 2 + w0[1] ** 2)
    tau = k["L"] / (w0[1] * k["Rr0"])
    t = OPEN_LOOP_SECONDS
    predicted = ES * q * (t - tau * (1.0 - math.exp(-t / tau)))
    assert x[-1, 0] - x[0, 0] == pytest.approx(predicted, rel=0.03)


def test_trajectory_matches_independent_velocity_form_integration(speed_hold_run):
    """Replay the plant's held torques through an RK4 integration of eqs. 5, 12, 14-16
    written in the velocity form: the two integrations agree."""
    flat, x, h, M = (speed_hold_run[k] for k in ("flat", "x", "h", "M"))
    k = phys(flat)
    y = np.array([x[0, 0], x[0, 1] * x[0, 5], x[0, 2] * x[0, 6], x[0, 5], x[0, 6]])
    n = 8
    dt = h / n
    ys = [y]
    for M_u, M_r in M:
        for _ in range(n):
            k1 = _velocity_form_rhs(k, y, M_u, M_r)
            k2 = _velocity_form_rhs(k, y + 0.5 * dt * k1, M_u, M_r)
            k3 = _velocity_form_rhs(k, y + 0.5 * dt * k2, M_u, M_r)
            k4 = _velocity_form_rhs(k, y + dt * k3, M_u, M_r)
            y = y + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        ys.append(y)
    ys = np.array(ys)
    assert np.max(np.abs(ys[:, 0] - x[:, 0])) < 1e-6 * np.max(x[:, 0])       # T
    assert np.max(np.abs(ys[:, 1] - x[:, 1] * x[:, 5])) < 1e-9                # v_u
    assert np.max(np.abs(ys[:, 2] - x[:, 2] * x[:, 6])) < 1e-9                # v_r
    assert np.max(np.abs(ys[:, 3] - x[:, 5])) < 1e-12                         # r_u
    assert np.max(np.abs(ys[:, 4] - x[:, 6])) < 1e-12                         # r_r


# ---------------------------------------------------------------------------------------
# 4b. closed loop at constant line speed: w_u rises, w_r falls
# ---------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def closed_loop_run():
    return simulate(observer__type="hgdob", controller__switching="saturation")


def test_closed_loop_roll_speed_trends(closed_loop_run):
    """At a constant surface speed v, eqs. 5/12 give r dr = -+ a v dt / (2 pi), i.e.
    r(t)^2 = R0^2 -+ a v t / pi; the controller holds v_r = 1 m/s and T = T_in, so
    v_u = v_r and w = v / r: the unwinder speeds up, the rewinder slows down."""
    r = closed_loop_run
    assert r.end_reason is None
    tr, t = r.truth, r.t
    k = phys(r.params)
    v = 1.0
    after = t >= 0.5
    # monotonic trends once the transient is over
    assert np.all(np.diff(tr["omega_u"][after]) > 0.0)
    assert np.all(np.diff(tr["omega_r"][after]) < 0.0)
    t_end = t[-1]
    r_u_pred = math.sqrt(k["Ru0"] ** 2 - k["a"] * v * t_end / math.pi)
    r_r_pred = math.sqrt(k["Rr0"] ** 2 + k["a"] * v * t_end / math.pi)
    assert tr["r_u"][-1] == pytest.approx(r_u_pred, rel=1e-6)
    assert tr["r_r"][-1] == pytest.approx(r_r_pred, rel=1e-6)
    assert tr["omega_u"][-1] == pytest.approx(v / r_u_pred, rel=1e-4)
    assert tr["omega_r"][-1] == pytest.approx(v / r_r_pred, rel=1e-4)
    # the size of the trend: ~ +0.8 % for the unwinder, ~ -3 % for the rewinder over 10 s
    assert tr["omega_u"][-1] / tr["omega_u"][0] - 1 == pytest.approx(
        k["Ru0"] / r_u_pred - 1, rel=0.05)
    assert tr["omega_r"][-1] / tr["omega_r"][0] - 1 == pytest.approx(
        k["Rr0"] / r_r_pred - 1, rel=0.05)


# ---------------------------------------------------------------------------------------
# 5. slack web
# ---------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def slack_run():
    """Open loop, no disturbances.  0-0.3 s: free unwinder (M_u = 0), rewinder braked
    (M_r = -1 N m) so v_r < v_u and the web goes slack; afterwards M_r = +5 N m takes
    the slack up again.  Stops 50 ms after the web carries tension again."""
    flat = quiet_flat()
    plant = Plant(PlantConfig.from_flat(flat))
    rows = []
    retaut = None
    for k in range(3000):
        M_r = -1.0 if k < 300 else 5.0
        assert plant.step(0.0, M_r) is None
        m, tr = plant.measure(), plant.truth()
        rows.append((m.t, m.tension, tr.slack, plant.state[0], m.omega_u, m.omega_r,
                     tr.r_u, tr.r_r, tr.J_u, tr.J_r, m.torque_u, m.torque_r, tr.tension))
        if retaut is None and k > 300 and m.tension > 0.0:
            retaut = k
        if retaut is not None and k > retaut + 50:
            break
    cols = ("t", "T", "slack", "z", "w_u", "w_r", "r_u", "r_r", "J_u", "J_r", "M_u", "M_r",
            "T_true")
    a = np.array(rows)
    return flat, {c: a[:, i] for i, c in enumerate(cols)}


def test_slack_web_carries_no_tension(slack_run):
    flat, d = slack_run
    slack = d["slack"] > 0
    assert slack.sum() > 300                       # it really went slack for a while
    assert np.all(d["T"][slack] == 0.0)            # measured tension exactly zero
    assert np.all(d["T_true"][slack] == 0.0)
    assert np.all(d["z"][slack] < 0.0)
    assert np.all(d["T"] >= 0.0)
    assert not np.any((d["T"] > 0) & slack)


def test_slack_grows_as_speed_difference_integral(slack_run):
    """With T = 0, eq. 1 gives L dz/dt = E S (v_r - v_u) + v_u T_in and slack = -z L/(E S),
    so d(slack)/dt = (v_u - v_r) - v_u T_in / (E S)."""
    flat, d = slack_run
    k = phys(flat)
    ES = k["E"] * k["w"] * k["a"]
    v_u, v_r = d["w_u"] * d["r_u"], d["w_r"] * d["r_r"]
    idx = np.flatnonzero(d["slack"] > 0)
    i0, i1 = idx[0] + 1, idx[0] + 250                # both inside the slack phase
    assert np.all(d["slack"][i0:i1 + 1] > 0)
    h = d["t"][1] - d["t"][0]
    rate = (v_u - v_r) - v_u * k["T_in"] / ES
    predicted = trapz(rate[i0:i1 + 1], dx=h)
    assert d["slack"][i1] - d["slack"][i0] == pytest.approx(predicted, rel=1e-4)
    # the plain speed-difference integral is the rough picture (T_in/ES ~ 0.13 %)
    rough = trapz((v_u - v_r)[i0:i1 + 1], dx=h)
    assert d["slack"][i1] - d["slack"][i0] == pytest.approx(rough, rel=0.1)


def test_slack_rolls_feel_no_tension(slack_run):
    """While slack, eqs. 18-19 with T = 0: dw/dt from the samples matches the torque,
    friction and inertia-change terms alone (a negative z does not act on the rolls)."""
    flat, d = slack_run
    k = phys(flat)
    awr = k["a"] * k["w"] * k["rho"]
    h = d["t"][1] - d["t"][0]
    idx = np.flatnonzero(d["slack"] > 0)
    for i in idx[5:-5:20]:
        if not d["slack"][i + 1] > 0:
            continue

        def mid(c, i=i):
            return 0.5 * (d[c][i] + d[c][i + 1])
        M_r = d["M_r"][i + 1]                       # torque held over i -> i+1
        w_r, r_r, J_r = mid("w_r"), mid("r_r"), mid("J_r")
        expect_r = (M_r - k["br"] * w_r - awr * r_r ** 3 * w_r ** 2) / J_r
        assert (d["w_r"][i + 1] - d["w_r"][i]) / h == pytest.approx(expect_r, rel=1e-5)
        w_u, r_u, J_u = mid("w_u"), mid("r_u"), mid("J_u")
        expect_u = (-d["M_u"][i + 1] - k["bu"] * w_u + awr * r_u ** 3 * w_u ** 2) / J_u
        assert (d["w_u"][i + 1] - d["w_u"][i]) / h == pytest.approx(expect_u, rel=1e-3)


def test_slack_taken_up_then_tension_rises(slack_run):
    flat, d = slack_run
    after = d["t"] > 0.3
    slack_after = d["slack"][after]
    T_after = d["T"][after]
    # slack shrinks once the rewinder is driven faster
    first_taut = np.argmax(T_after > 0.0)
    assert first_taut > 0
    assert np.all(slack_after[:first_taut] > 0)
    peak = np.argmax(slack_after)
    assert np.all(np.diff(slack_after[peak:first_taut]) < 0)
    # tension is zero up to the take-up, then rises
    assert np.all(T_after[:first_taut] == 0.0)
    assert T_after[first_taut + 20] > T_after[first_taut] > 0.0
    assert T_after[first_taut + 20] > 1.0


# ---------------------------------------------------------------------------------------
# 6. drive limits, core, break
# ---------------------------------------------------------------------------------------

def test_torque_clipping_and_nan():
    plant = Plant(PlantConfig.from_flat(quiet_flat(**{"unwinder.torque_limit": 7.0,
                                                       "rewinder.torque_limit": 3.0})))
    assert plant.clip_torques(1e6, -1e6) == (7.0, -3.0)
    assert plant.clip_torques(-8.0, 2.5) == (-7.0, 2.5)
    assert plant.clip_torques(float("nan"), float("nan")) == (0.0, 0.0)
    plant.step(100.0, -100.0)
    m = plant.measure()
    assert (m.torque_u, m.torque_r) == (7.0, -3.0)
    plant.step(float("nan"), 1.0)
    m = plant.measure()
    assert (m.torque_u, m.torque_r) == (0.0, 1.0)
    assert all(math.isfinite(v) for v in plant.state)


def test_clipped_torque_is_what_acts():
    """A 1e6 N m command accelerates the roll exactly as the limit does."""
    a = Plant(PlantConfig.from_flat(quiet_flat()))
    b = Plant(PlantConfig.from_flat(quiet_flat()))
    for _ in range(5):
        a.step(1e6, -1e6)
        b.step(20.0, -20.0)
    assert a.state == b.state


def test_unwinder_reaching_core_ends_run():
    """R_u0 just above the core: at v ~ 1 m/s, r^2 = R0^2 - a v t / pi reaches R_c^2 at
    t = pi (R0^2 - R_c^2) / (a v) ~ 0.503 s."""
    r = simulate(observer__type="hgdob", controller__switching="saturation",
                 unwinder__initial_radius=0.0401, loop__duration=2.0)
    assert r.end_reason is not None and "core" in r.end_reason
    t_pred = math.pi * (0.0401 ** 2 - 0.04 ** 2) / (50e-6 * 1.0)
    assert abs(r.t[-1] - t_pred) < 3e-3
    assert r.truth["r_u"][-1] <= 0.04 < r.truth["r_u"][-2]


def test_web_break_is_detected_and_the_controller_ramps_down():
    """Tension above the break tension breaks the web: from then on the plant carries no
    tension, the run goes on, and the controller's supervisor goes to its safe action
    (torques ramped to zero at safety.torque_ramp) after safety.slack_time."""
    r = simulate(observer__type="hgdob", controller__switching="saturation",
                 web__break_tension=45.0, loop__duration=2.0)
    assert r.end_reason is None                      # a break does not end the run
    broken = r.truth["broken"] > 0
    k_break = int(np.argmax(broken))
    assert 0 < k_break and np.all(broken[k_break:]) and not np.any(broken[:k_break])
    assert np.all(r.truth["tension"][k_break:] == 0.0)
    assert np.all(r.truth["tension"][:k_break] <= 45.0)
    safe = r.control["safe_mode"] > 0
    k_safe = int(np.argmax(safe))
    # slack_time 0.02 s at 1 kHz: 20 samples after the first zero reading
    assert k_safe - k_break == 20
    assert np.all(safe[k_safe:])
    # torques fall by exactly torque_ramp * h per sample until they reach zero
    m_u = r.control["torque_u"][k_safe - 1:]
    steps = -np.diff(np.abs(m_u))
    nonzero = np.abs(m_u[1:]) > 0
    assert np.allclose(steps[nonzero], 50.0 * 1e-3)
    assert r.control["torque_u"][-1] == 0.0 and r.control["torque_r"][-1] == 0.0


def test_commanded_break_time():
    r = simulate(observer__type="none", loop__duration=1.0, plant__break_time=0.5)
    broken = r.truth["broken"] > 0
    assert r.t[int(np.argmax(broken))] == pytest.approx(0.5, abs=1.5e-3)
    assert r.control["safe_mode"][-1] == 1.0


def test_step_after_end_does_nothing():
    plant = Plant(PlantConfig.from_flat(quiet_flat(**{"unwinder.initial_radius": 0.04001})))
    reason = None
    for _ in range(20000):
        reason = plant.step(0.0, 0.0)
        if reason:
            break
    assert reason and "core" in reason
    state = list(plant.state)
    assert plant.step(10.0, 5.0) == reason
    assert plant.state == state


# ---------------------------------------------------------------------------------------
# 7. lumped disturbances of the truth
# ---------------------------------------------------------------------------------------

def test_lumped_disturbance_equals_injected_without_mismatch():
    r = simulate(observer__type="hgdob", controller__switching="saturation",
                 loop__duration=1.0)
    tr = r.truth
    # rounding only: dT/dt is a difference of terms of size c1 w_u ~ 1.2e5 N/s, the roll
    # rates of terms ~ 3 rad/s^2, each good to ~1e-16 relative
    for ch, scale, tol in (("T", 0.9, 1e-9), ("u", 0.3, 1e-12), ("r", 0.6, 1e-12)):
        assert np.max(np.abs(tr[f"ext_{ch}"])) == pytest.approx(scale, rel=1e-3)
        assert np.max(np.abs(tr[f"d_{ch}"] - tr[f"ext_{ch}"])) < tol


def test_lumped_disturbance_contains_delta_c_terms_with_mismatch():
    """d = injected + (c_true - c_nominal) . terms of eqs. 17-19 (eqs. 21-23)."""
    scales = dict(inertia_scale=1.25, friction_scale=1.5, modulus_scale=1.1)
    r = simulate(observer__type="hgdob", controller__switching="saturation",
                 loop__duration=1.0, **{f"plant__mismatch__{k}": v for k, v in scales.items()})
    tr, m = r.truth, r.measurement
    nom, true = phys(r.params), phys(r.params, **scales)
    worst = {"T": 0.0, "u": 0.0, "r": 0.0}
    size = {"T": 0.0, "u": 0.0, "r": 0.0}
    for i in range(1, len(r.t), 37):
        cn = coefficients_by_hand(nom, tr["r_u"][i], tr["r_r"][i])
        ct = coefficients_by_hand(true, tr["r_u"][i], tr["r_r"][i])
        dc = {key: ct[key] - cn[key] for key in cn}
        T, w_u, w_r = tr["tension"][i], tr["omega_u"][i], tr["omega_r"][i]
        M_u, M_r = m["torque_u"][i], m["torque_r"][i]
        expect = {
            "T": dc["c1"] * w_u + dc["c2"] * w_r * T + dc["c3"] * w_r,
            "u": dc["c4"] * M_u + dc["c5"] * T + dc["c6"] * w_u + dc["c7"] * w_u ** 2,
            "r": dc["c8"] * M_r + dc["c9"] * T + dc["c10"] * w_r + dc["c11"] * w_r ** 2,
        }
        for ch in "Tur":
            got = tr[f"d_{ch}"][i] - tr[f"ext_{ch}"][i]
            worst[ch] = max(worst[ch], abs(got - expect[ch]))
            size[ch] = max(size[ch], abs(expect[ch]))
    for ch, tol in (("T", 1e-9), ("u", 1e-12), ("r", 1e-12)):   # rounding, as above
        assert size[ch] > 1e-2                      # the mismatch terms are not negligible
        assert worst[ch] < tol, ch


# ---------------------------------------------------------------------------------------
# 8. the fast integrator is the reference RK4
# ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("substeps", [1, 3])
@pytest.mark.parametrize("broken", [False, True])
def test_fast_integrator_equals_reference_rk4(substeps, broken):
    """Plant._integrate (inlined, the hot path) gives the same numbers as RK4 written on
    Plant.derivatives, with mismatch and disturbances, taut, slack and broken."""
    import random
    flat = P.validate({**P.defaults(), "plant.substeps": substeps,
                       "plant.mismatch.inertia_scale": 1.3,
                       "plant.mismatch.friction_scale": 3.0,
                       "disturbance.tension.offset": 0.4})
    plant = Plant(PlantConfig.from_flat(flat))
    plant.broken = broken
    rng = random.Random(7)
    for _ in range(100):
        x = [rng.uniform(-5.0, 80.0), rng.uniform(5.0, 15.0), rng.uniform(15.0, 25.0),
             rng.uniform(0.0, 500.0), rng.uniform(0.0, 500.0)]
        t, mu, mr = rng.uniform(0.0, 10.0), rng.uniform(-20.0, 20.0), rng.uniform(-20.0, 20.0)
        fast = plant._integrate(t, x, mu, mr)
        ref = plant.rk4_reference(t, x, mu, mr)
        assert fast == pytest.approx(ref, rel=1e-13, abs=1e-13)


def test_one_substep_is_converged():
    """RK4 at the 1 ms control period is already converged for this plant: 1 substep is
    within 1e-6 N of 16 substeps (measured: 4e-8 N), far below any tracking error."""
    ref = simulate(observer__type="hgdob", plant__substeps=16, loop__duration=2.0)
    one = simulate(observer__type="hgdob", plant__substeps=1, loop__duration=2.0)
    err = np.max(np.abs(one.truth["tension"] - ref.truth["tension"]))
    assert err < 1e-6
    assert err < 0.01 * ref.summary["tension_rms"]


def test_coefficient_cache_matches_fresh_computation():
    """R2RModel keeps its last coefficients; asking for other radii and back must give
    exactly what a fresh model computes (the cache is keyed on both radii)."""
    from r2r_control.core import parameters as P
    from r2r_control.core.model import R2RModel, R2RParameters

    params = R2RParameters.from_flat(P.defaults())
    model = R2RModel(params)
    radii = [(0.1, 0.05), (0.1, 0.0501), (0.0999, 0.05), (0.1, 0.05)]
    for r_u, r_r in radii:
        got = model.coefficients(r_u, r_r)
        fresh = R2RModel(params).coefficients(r_u, r_r)
        assert got == fresh and (got.r_u, got.r_r) == (r_u, r_r)
    assert model.coefficients(0.1, 0.05) is model.coefficients(0.1, 0.05)


@pytest.mark.parametrize("mismatch", [1.0, 1.3])
def test_truth_columns_equal_scalar_truth_bit_for_bit(mismatch):
    """simulate() computes the ground truth after the loop (Plant.truth_columns, numpy);
    the plant node publishes Plant.truth() per sample: both must give the same bits, for
    taut, slack and broken samples, with model mismatch and disturbances."""
    flat = P.validate({**P.defaults(), "plant.mismatch.inertia_scale": mismatch,
                       "plant.mismatch.friction_scale": mismatch,
                       "plant.mismatch.modulus_scale": mismatch,
                       "disturbance.tension.offset": 0.4})
    plant = Plant(PlantConfig.from_flat(flat))
    scalar, inputs, states = [], [], set()
    for k in range(600):
        # drive tension up, then let the web go slack, then break it
        torques = (-2.0, 3.0) if k < 200 else ((2.0, -1.0) if k < 400 else (0.5, 0.5))
        if k == 450:
            plant.broken = True
        states.add(plant.web_state)
        scalar.append(plant.truth())
        inputs.append(plant.truth_inputs())
        plant.step(*torques)
    assert states == {"taut", "slack", "broken"}
    columns = plant.truth_columns(np.array(inputs))
    for i, name in enumerate(Truth._fields):
        expected = np.array([row[i] for row in scalar])
        assert np.array_equal(columns[name], expected), name
