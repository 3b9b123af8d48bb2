"""Disturbance observers of the core (HGDOB eqs. 53-56, fuzzy eqs. 73-79).

Expected values are derived here:

* HGDOB, exactly discretised (observers.py docstring):
  d[k] = alpha d[k-1] + (1 - alpha) (mean of dx/dt - f - g u over the interval),
  alpha = exp(-h/eps); explicit Euler has alpha = 1 - h/eps instead.  For measurements
  that satisfy x' = f + g u + d with d constant and x constant, the estimate is exactly
  d (1 - alpha^k).
* For a sinusoid d = A sin(w t), the estimate lags by the filter's group delay
  alpha/(1 - alpha) samples plus the half sample of the interval mean:
  tau = h (alpha/(1 - alpha) + 1/2); error amplitude ~ A w tau, RMS ~ A w tau / sqrt 2.
  (h = eps = 1 ms: tau = 1.08 ms, RMS error 0.23 % of A at 3 rad/s.)
* Fuzzy: Gaussian sets centred at -R + 2 R i/(n - 1), standard deviation = spacing
  2 R/(n - 1), normalised; D' = sigma S Lambda(S) (explicit Euler), projected to
  [-bound, bound].
"""
import math

import numpy as np
import pytest

from r2r_control.core import parameters as P
from r2r_control.core.controllers import CascadedSMC
from r2r_control.core.model import R2RModel, R2RParameters
from r2r_control.core.observers import (FuzzyObserver, HighGainObserver, NullObserver,
                                        Surfaces, make_observer)
from r2r_control.core.plant import Measurement, Plant, PlantConfig
from r2r_control.core.simulation import simulate

H = 1e-3                                   # default sample period
CHANNELS = ("tension", "unwinder", "rewinder")
AMPLITUDES = {"T": 0.9, "u": 0.3, "r": 0.6}   # Section 5
OFFSETS = (2.0, 0.5, -0.4)                 # constant test disturbances


def nominal():
    return R2RParameters.from_flat(P.validate(P.defaults()))


def predicted_lag_rms(amplitude, freq, h, eps):
    alpha = math.exp(-h / eps)
    tau = h * (alpha / (1.0 - alpha) + 0.5)
    return amplitude * freq * tau / math.sqrt(2.0)


# ---------------------------------------------------------------------------------------
# synthetic measurements: x constant, torques such that f + g u + d = 0
# ---------------------------------------------------------------------------------------

def steady_measurements(d, n, T=50.0, w_r=19.0, th_u=300.0, th_r=500.0):
    """n identical samples in which x' = f + g u + d = 0 holds exactly."""
    model = R2RModel(nominal())
    c = model.coefficients(*model.radii(th_u, th_r))
    # tension channel: c1 w_u + c2 w_r T + c3 w_r = -d_T
    w_u = (-d[0] - c.c2 * w_r * T - c.c3 * w_r) / c.c1
    f_u = c.c5 * T + c.c6 * w_u + c.c7 * w_u ** 2
    f_r = c.c9 * T + c.c10 * w_r + c.c11 * w_r ** 2
    M_u = -(f_u + d[1]) / c.c4
    M_r = -(f_r + d[2]) / c.c8
    ms = []
    for k in range(n):
        ms.append(Measurement(k * H, T, w_u, w_r, th_u, th_r, M_u if k else 0.0,
                              M_r if k else 0.0, w_r * c.r_r, 0.0))
    return ms


@pytest.mark.parametrize("eps", [H, 10 * H, 0.5 * H])
def test_hgdob_exact_constant_disturbance_geometric(eps):
    """Exact discretisation on exact data: d[k] = d (1 - exp(-k h/eps)), so the error
    is below 1 % after 10 eps and the steady estimate is unbiased."""
    d = np.array(OFFSETS)
    n = int(round(40 * eps / H)) + 1
    obs = HighGainObserver(nominal(), H, (eps, eps, eps), "exact")
    est = np.array([obs.update(m) for m in steady_measurements(d, n)])
    k = np.arange(n)[:, None]
    expected = d * (1.0 - np.exp(-k * H / eps))
    # abs tolerance: rounding of chi ~ x/eps (T/eps = 5e4) times a few 1e-16
    assert np.max(np.abs(est - expected)) < 1e-9
    k10 = int(round(10 * eps / H))
    assert np.all(np.abs(est[k10] - d) < 0.01 * np.abs(d))
    assert np.all(np.abs(est[-1] - d) < 1e-6 * np.abs(d))


def test_hgdob_euler_constant_disturbance_geometric():
    """Explicit Euler has the pole 1 - h/eps: at eps = 2 h, d[k] = d (1 - 0.5^k)."""
    d = np.array(OFFSETS)
    obs = HighGainObserver(nominal(), H, (2 * H,) * 3, "euler")
    est = np.array([obs.update(m) for m in steady_measurements(d, 30)])
    expected = d * (1.0 - 0.5 ** np.arange(30)[:, None])
    assert np.max(np.abs(est - expected)) < 1e-9


def test_hgdob_euler_diverges_below_half_period():
    """eps = 0.4 h: pole 1 - 2.5 = -1.5, the error grows as 1.5^k."""
    d = np.array(OFFSETS)
    obs = HighGainObserver(nominal(), H, (0.4 * H,) * 3, "euler")
    est = np.array([obs.update(m) for m in steady_measurements(d, 41)])
    err = np.abs(est - d)
    assert np.all(err[40] > 1e6 * np.abs(d))
    assert err[40, 0] / err[39, 0] == pytest.approx(1.5, rel=1e-6)
    # the exact discretisation at the same eps converges
    obs = HighGainObserver(nominal(), H, (0.4 * H,) * 3, "exact")
    est = np.array([obs.update(m) for m in steady_measurements(d, 41)])
    assert np.all(np.abs(est[-1] - d) < 1e-9 * np.abs(d))


def test_hgdob_rejects_bad_construction():
    with pytest.raises(ValueError):
        HighGainObserver(nominal(), H, (1e-3, 0.0, 1e-3))
    with pytest.raises(ValueError):
        HighGainObserver(nominal(), H, (1e-3, 1e-3, -1e-3))
    with pytest.raises(ValueError):
        HighGainObserver(nominal(), H, (1e-3,) * 3, "rk4")


# ---------------------------------------------------------------------------------------
# HGDOB on the plant: constant disturbance, observer passive (not fed back)
# ---------------------------------------------------------------------------------------

def passive_run(eps, discretization, seconds=0.5):
    """SMC-sat without compensation keeps the loop closed; the observer only watches.
    Constant disturbances, start at the set point (no big transient)."""
    flat = P.defaults()
    for ch, off in zip(CHANNELS, OFFSETS):
        flat[f"disturbance.{ch}.amplitude"] = 0.0
        flat[f"disturbance.{ch}.offset"] = off
    flat["plant.initial_tension"] = 50.0
    flat["controller.switching"] = "saturation"
    flat = P.validate(flat)
    plant = Plant(PlantConfig.from_flat(flat))
    ctrl = CascadedSMC.from_flat(flat)
    obs = HighGainObserver(plant.config.nominal, H, (eps,) * 3, discretization)
    m = plant.measure()
    est, truth = [obs.update(m)], [plant.truth()]
    for _ in range(int(round(seconds / H))):
        out = ctrl.compute(m, None)
        assert plant.step(out.torque_u, out.torque_r) is None
        m = plant.measure()
        est.append(obs.update(m))
        truth.append(plant.truth())
    tr = np.array([[t.d_T, t.d_u, t.d_r] for t in truth])
    return np.array(est), tr


@pytest.mark.parametrize("eps", [H, 10 * H])
def test_hgdob_on_plant_constant_disturbance(eps):
    est, tr = passive_run(eps, "exact")
    d = np.array(OFFSETS)
    assert np.max(np.abs(tr - d)) < 1e-9             # no mismatch: lumped == injected
    rel = np.abs(est - tr) / np.abs(d)
    assert np.all(rel[int(round(10 * eps / H))] < 0.01)
    steady = rel[-100:].max(axis=0)
    # roll channels: unbiased to rounding.  Tension channel: the trapezoid mean of f
    # over a sample is off by h^2 f''/12 (f bends inside a sample while the torque
    # is held); measured 8.5e-7 of 2 N/s.
    assert steady[1] < 1e-8 and steady[2] < 1e-8
    assert steady[0] < 5e-6


def test_hgdob_exact_less_biased_than_euler():
    """At h/eps = 1 explicit Euler takes the model at the start of the interval, a bias
    of h f'/2 on the roll channels; the exact form averages it away."""
    est_x, tr = passive_run(H, "exact")
    est_e, _ = passive_run(H, "euler")
    bias_x = np.abs(est_x[-100:] - tr[-100:]).max(axis=0)[1:]
    bias_e = np.abs(est_e[-100:] - tr[-100:]).max(axis=0)[1:]
    assert np.all(bias_e > 100 * bias_x)


# ---------------------------------------------------------------------------------------
# HGDOB in closed loop on sinusoidal disturbances
# ---------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tension_only_run():
    return simulate(observer__type="hgdob", controller__switching="saturation",
                    loop__duration=4.0, disturbance__unwinder__amplitude=0.0,
                    disturbance__rewinder__amplitude=0.0)


def test_hgdob_tracks_tension_sinusoid(tension_only_run):
    r = tension_only_run
    assert r.end_reason is None
    err = r.summary["d_T_err_rms"]
    pred = predicted_lag_rms(0.9, 3.0, H, 1e-3)
    print(f"\nHGDOB d_T only: RMS error {err:.3e} N/s = {100 * err / 0.9:.3f} % of 0.9 "
          f"(lag prediction {100 * pred / 0.9:.3f} %)")
    assert err < 0.01 * 0.9
    assert err == pytest.approx(pred, rel=0.1)
    # the other channels carry no disturbance: their estimates stay tiny
    for ch in ("u", "r"):
        assert r.summary[f"d_{ch}_err_rms"] < 1e-4


@pytest.fixture(scope="module")
def paper_hgdob_run():
    return simulate(observer__type="hgdob", controller__switching="saturation")


def test_hgdob_tracks_all_channels_paper_scenario(paper_hgdob_run):
    r = paper_hgdob_run
    assert r.end_reason is None
    for ch, amp in AMPLITUDES.items():
        err = r.summary[f"d_{ch}_err_rms"]
        pred = predicted_lag_rms(amp, 3.0, H, 1e-3)
        print(f"\nHGDOB paper scenario d_{ch}: RMS error {100 * err / amp:.3f} % of {amp}")
        assert err < 0.05 * amp                   # the criterion
        assert err == pytest.approx(pred, rel=0.1)


def test_hgdob_exact_stable_at_half_sample_eps():
    """eps = h/2 (allowed for 'exact'): stable and, with the smaller lag, better."""
    eps = 0.5 * H
    r = simulate(observer__type="hgdob", controller__switching="saturation",
                 loop__duration=2.0, observer__hgdob__eps_tension=eps,
                 observer__hgdob__eps_unwinder=eps, observer__hgdob__eps_rewinder=eps)
    assert r.end_reason is None
    for ch, amp in AMPLITUDES.items():
        est = r.estimate[f"d_{ch}"]
        assert np.all(np.isfinite(est)) and np.max(np.abs(est)) < 2 * amp + 1.0
        pred = predicted_lag_rms(amp, 3.0, H, eps)
        assert r.summary[f"d_{ch}_err_rms"] == pytest.approx(pred, rel=0.15)


def test_euler_below_half_period_refused_by_validation():
    flat = P.defaults()
    flat["observer.hgdob.discretization"] = "euler"
    flat["observer.hgdob.eps_unwinder"] = 0.4 * H
    with pytest.raises(P.ParameterError) as exc:
        P.validate(flat)
    assert "observer.hgdob.eps_unwinder" in str(exc.value)
    assert "euler" in str(exc.value).lower()
    flat["observer.hgdob.eps_unwinder"] = 0.6 * H      # stable for Euler: accepted
    P.validate(flat)
    flat["observer.hgdob.discretization"] = "exact"
    flat["observer.hgdob.eps_unwinder"] = 0.4 * H      # fine for the exact form
    P.validate(flat)
    with pytest.raises(P.ParameterError):
        simulate(observer__type="hgdob", observer__hgdob__discretization="euler",
                 observer__hgdob__eps_tension=0.4 * H, loop__duration=0.01)


# ---------------------------------------------------------------------------------------
# fuzzy observer
# ---------------------------------------------------------------------------------------

def fuzzy(**kw):
    args = dict(period=H, rules=7, ranges=(0.5, 0.01, 0.01), sigmas=(5e4, 5e4, 5e4),
                bounds=(100.0, 20.0, 20.0), leakage=0.0)
    args.update(kw)
    return FuzzyObserver(**args)


def test_fuzzy_firing_strengths_match_hand_gaussians():
    obs = fuzzy(rules=5, ranges=(0.4, 0.02, 0.01))
    rng = np.random.default_rng(3)
    for ch, R in enumerate((0.4, 0.02, 0.01)):
        centres = [-R + 2 * R * i / 4 for i in range(5)]
        sd = 2 * R / 4
        for s in list(rng.uniform(-2 * R, 2 * R, 20)) + [0.0, R, -R]:
            mu = [math.exp(-(s - c) ** 2 / (2 * sd ** 2)) for c in centres]
            expected = [m / sum(mu) for m in mu]
            lam = obs.firing_strengths(ch, s)
            assert lam == pytest.approx(expected, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("rules", [2, 7, 101])
def test_fuzzy_firing_strengths_partition_of_unity(rules):
    obs = fuzzy(rules=rules)
    for ch, R in enumerate(obs.ranges):
        for s in np.concatenate([np.linspace(-3 * R, 3 * R, 61), [1e3 * R, -1e3 * R, 1e300]]):
            with np.errstate(over="ignore"):        # (1e300 - c)^2 overflows to inf
                lam = obs.firing_strengths(ch, float(s))
            assert np.all(lam >= 0.0)
            assert lam.sum() == pytest.approx(1.0, abs=1e-12)
        # the rule nearest to S fires strongest
        spacing = 2 * R / (rules - 1)
        assert np.argmax(obs.firing_strengths(ch, R - 0.25 * spacing)) == rules - 1
        assert np.argmax(obs.firing_strengths(ch, -R + 1.2 * spacing)) == 1


def test_fuzzy_outermost_rule_fires_far_outside():
    obs = fuzzy()
    for ch, R in enumerate(obs.ranges):
        far_hi = obs.firing_strengths(ch, 1e4 * R)
        far_lo = obs.firing_strengths(ch, -1e4 * R)
        assert far_hi[-1] == 1.0 and far_hi[:-1].sum() == 0.0
        assert far_lo[0] == 1.0 and far_lo[1:].sum() == 0.0
        # moderately outside: outermost still dominant
        assert np.argmax(obs.firing_strengths(ch, 3 * R)) == obs.rules - 1
        assert obs.firing_strengths(ch, 3 * R)[-1] > 0.99


def test_fuzzy_adaptation_step_is_eq77():
    """One update: D = h sigma S Lambda(S) (from zero), estimate = D . Lambda(S)."""
    obs = fuzzy(sigmas=(1e3, 2e3, 3e3))
    m = Measurement(0.0, 50.0, 10.0, 20.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    s = (0.1, -0.004, 0.002)
    est = obs.update(m, Surfaces(*s))
    for ch in range(3):
        lam = obs.firing_strengths(ch, s[ch])
        D = H * obs.sigmas[ch] * s[ch] * lam
        assert obs.weights[ch] == pytest.approx(D, rel=1e-12, abs=1e-18)
        assert est[ch] == pytest.approx(float(D @ lam), rel=1e-12, abs=1e-18)
    # sign: a positive surface raises the estimate (u = (1/g)(-f - d_hat ...))
    assert est[0] > 0 and est[1] < 0 and est[2] > 0


def test_fuzzy_first_sample_does_not_adapt():
    obs = fuzzy()
    m = Measurement(0.0, 50.0, 10.0, 20.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    assert tuple(obs.update(m, None)) == (0.0, 0.0, 0.0)
    assert all(np.all(w == 0) for w in obs.weights)


def test_fuzzy_projection_keeps_weights_bounded():
    obs = fuzzy(sigmas=(1e9, 1e9, 1e9), bounds=(3.0, 2.0, 1.0))
    m = Measurement(0.0, 50.0, 10.0, 20.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    rng = np.random.default_rng(0)
    for k in range(300):
        s = rng.choice([-1.0, 1.0], 3) * rng.uniform(0.0, 1e6, 3) * (k % 7 + 1)
        est = obs.update(m, Surfaces(*s))
        for ch, b in enumerate((3.0, 2.0, 1.0)):
            assert np.all(np.abs(obs.weights[ch]) <= b)
            assert abs(est[ch]) <= b * (1 + 1e-12)
    # a huge constant surface drives the fired weights to exactly the bound
    for _ in range(5):
        obs.update(m, Surfaces(1e6, 1e6, -1e6))
    assert obs.weights[0][-1] == 3.0 and obs.weights[1][-1] == 2.0
    assert obs.weights[2][0] == -1.0


def test_fuzzy_adaptation_frozen_while_saturated():
    m = Measurement(0.0, 50.0, 10.0, 20.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    obs = fuzzy()
    obs.update(m, Surfaces(0.1, 0.005, 0.005))
    before = [w.copy() for w in obs.weights]
    # unwinder drive saturated: the tension (W_ud -> M_u) and unwinder channels freeze
    obs.update(m, Surfaces(0.2, 0.008, 0.003, saturated_u=True, saturated_r=False))
    assert np.array_equal(obs.weights[0], before[0])
    assert np.array_equal(obs.weights[1], before[1])
    assert not np.array_equal(obs.weights[2], before[2])
    before = [w.copy() for w in obs.weights]
    obs.update(m, Surfaces(0.2, 0.008, 0.003, saturated_u=False, saturated_r=True))
    assert not np.array_equal(obs.weights[0], before[0])
    assert not np.array_equal(obs.weights[1], before[1])
    assert np.array_equal(obs.weights[2], before[2])


def test_fuzzy_leakage_decays_weights():
    """S = 0: D' = -leakage D, explicit Euler: D[k] = (1 - h leakage)^k D[0]."""
    m = Measurement(0.0, 50.0, 10.0, 20.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    obs = fuzzy(leakage=10.0)
    obs.update(m, Surfaces(0.3, 0.006, -0.006))
    w0 = [w.copy() for w in obs.weights]
    for _ in range(50):
        obs.update(m, Surfaces(0.0, 0.0, 0.0))
    for ch in range(3):
        assert obs.weights[ch] == pytest.approx(w0[ch] * (1 - H * 10.0) ** 50, rel=1e-12)


def test_fuzzy_converges_to_constant_disturbance_closed_loop():
    """Constant d in closed loop (fuzzy + saturation): measured max relative error
    2.2e-4 for t >= 0.5 s and 1.1e-5 for t >= 1 s; bounds 10x those."""
    kw = {f"disturbance__{ch}__amplitude": 0.0 for ch in CHANNELS}
    kw.update({f"disturbance__{ch}__offset": v for ch, v in zip(CHANNELS, OFFSETS)})
    r = simulate(observer__type="fuzzy", controller__switching="saturation",
                 loop__duration=2.0, **kw)
    assert r.end_reason is None
    t = r.t
    for ch, d in zip("Tur", OFFSETS):
        rel = np.abs(r.estimate[f"d_{ch}"] - r.truth[f"d_{ch}"]) / abs(d)
        assert np.max(rel[t >= 0.5]) < 3e-3, ch
        assert np.max(rel[t >= 1.0]) < 1e-4, ch
    assert r.summary["tension_rms"] < 1e-5


# ---------------------------------------------------------------------------------------
# factory
# ---------------------------------------------------------------------------------------

def test_make_observer_builds_each_type():
    flat = P.validate(P.defaults())
    assert isinstance(make_observer(flat, "none"), NullObserver)
    hg = make_observer(flat, "hgdob")
    assert isinstance(hg, HighGainObserver)
    assert hg.eps == (flat["observer.hgdob.eps_tension"], flat["observer.hgdob.eps_unwinder"],
                      flat["observer.hgdob.eps_rewinder"])
    assert hg.period == pytest.approx(1.0 / flat["loop.rate_hz"])
    assert hg.discretization == flat["observer.hgdob.discretization"]
    fz = make_observer(flat, "fuzzy")
    assert isinstance(fz, FuzzyObserver)
    assert fz.rules == flat["observer.fuzzy.rules"]
    assert fz.bounds == (flat["observer.fuzzy.bound_tension"],
                         flat["observer.fuzzy.bound_unwinder"],
                         flat["observer.fuzzy.bound_rewinder"])
    assert fz.sigmas == (flat["observer.fuzzy.sigma_tension"],
                         flat["observer.fuzzy.sigma_unwinder"],
                         flat["observer.fuzzy.sigma_rewinder"])
    for kind in ("none", "hgdob", "fuzzy"):
        assert make_observer({**flat, "observer.type": kind}).kind == kind


def test_make_observer_refuses_unknown_type():
    flat = P.validate(P.defaults())
    with pytest.raises(ValueError, match="kalman"):
        make_observer(flat, "kalman")
    with pytest.raises(ValueError):
        make_observer({**flat, "observer.type": "kalman"})


def test_null_observer_is_zero():
    m = Measurement(0.0, 50.0, 10.0, 20.0, 0.0, 0.0, 1.0, 2.0, 1.0, 0.0)
    assert tuple(NullObserver().update(m, Surfaces(1.0, 1.0, 1.0))) == (0.0, 0.0, 0.0)
