"""Section 1, ``core``: steps per second of ``core.simulation.simulate()`` against a bare
RK4 floor and ``Plant.step`` alone, and the time of each part of the loop."""

from __future__ import annotations

import math
import time
from typing import Any, Callable, Dict, List, Tuple

from ..core import parameters as P
from ..core.controllers import CascadedSMC
from ..core.model import R2RModel, R2RParameters
from ..core.observers import Surfaces, make_observer
from ..core.plant import Plant, PlantConfig, sample_period
from ..core.simulation import simulate
from .stats import log, median, percentile

#: Steps per timed chunk of the floor and of Plant.step.
CHUNK = 50


def _paper_params(observer: str, **overrides: Any) -> Dict[str, Any]:
    """The paper scenario (the built-in defaults) with an observer and saturation."""
    return P.validate({**P.defaults(), "observer.type": observer,
                       "controller.switching": "saturation", **overrides})


def _disturbances(flat: Dict[str, Any]) -> List[Tuple[float, float, float, float]]:
    """(offset, amplitude, frequency, phase) of the tension, unwinder and rewinder
    disturbances."""
    dist = []
    for ch in ("tension", "unwinder", "rewinder"):
        b = f"disturbance.{ch}"
        dist.append((flat[f"{b}.offset"], flat[f"{b}.amplitude"], flat[f"{b}.frequency"],
                     flat[f"{b}.phase"]))
    return dist


def make_floor_step(flat: Dict[str, Any]) -> Callable:
    """A bare RK4 step of the plant's 5-state model in plain floats (no objects, no
    lists, derivative inlined as one local function): the floor under ``Plant.step``.

    Same model as ``core.plant.Plant`` (eqs. 1, 3, 17-20 with the slack rule and the
    Section 5 sinusoidal disturbances at every RK stage, true = nominal x mismatch),
    without the break / core / finite checks.  Returns ``step(state, t, M_u, M_r) ->
    state`` advancing one control period with ``plant.substeps`` RK4 steps.

    One function on purpose: the model's constants are plain-float closure cells of the
    two inner functions, which is what makes this the floor.
    """
    nominal = R2RParameters.from_flat(flat)
    p = nominal.with_mismatch(inertia_scale=flat["plant.mismatch.inertia_scale"],
                              friction_scale=flat["plant.mismatch.friction_scale"],
                              modulus_scale=flat["plant.mismatch.modulus_scale"])
    w, u, r = p.web, p.unwinder, p.rewinder
    es, L, T_in = w.stiffness, w.span_length, w.entry_tension
    esL, invL, TinL = es / L, 1.0 / L, T_in / L
    k = w.thickness / (2.0 * math.pi)
    hrwp = 0.5 * w.density * w.width * math.pi
    awr = w.thickness * w.width * w.density
    Ru0, Rr0, Ju0, Jr0 = u.initial_radius, r.initial_radius, u.core_inertia, r.core_inertia
    Rcu4, Rcr4, bu, br = u.core_radius ** 4, r.core_radius ** 4, u.friction, r.friction
    lim_u, lim_r = u.torque_limit, r.torque_limit
    (To, Ta, Tw, Tp), (uo, ua, uw, up), (ro, ra, rw, rp) = _disturbances(flat)
    n_sub = int(flat["plant.substeps"])
    h = sample_period(flat["loop.rate_hz"]) / n_sub
    hh, h6 = 0.5 * h, h / 6.0
    sin = math.sin

    def f(t, z, wu, wr, thu, thr, mu, mr):
        T = z if z > 0.0 else 0.0
        ru = Ru0 - k * thu
        rr = Rr0 + k * thr
        ru2 = ru * ru
        rr2 = rr * rr
        Ju = Ju0 + hrwp * (ru2 * ru2 - Rcu4)
        Jr = Jr0 + hrwp * (rr2 * rr2 - Rcr4)
        dz = (ru * TinL - esL * ru) * wu - rr * invL * wr * T + esL * rr * wr \
            + To + Ta * sin(Tw * t + Tp)
        dwu = (-mu + ru * T - bu * wu + awr * ru2 * ru * wu * wu) / Ju \
            + uo + ua * sin(uw * t + up)
        dwr = (mr - rr * T - br * wr - awr * rr2 * rr * wr * wr) / Jr \
            + ro + ra * sin(rw * t + rp)
        return dz, dwu, dwr, wu, wr

    def step(state, t, mu, mr):
        mu = lim_u if mu > lim_u else (-lim_u if mu < -lim_u else mu)
        mr = lim_r if mr > lim_r else (-lim_r if mr < -lim_r else mr)
        z, wu, wr, thu, thr = state
        for _ in range(n_sub):
            a1, b1, c1, d1, e1 = f(t, z, wu, wr, thu, thr, mu, mr)
            a2, b2, c2, d2, e2 = f(t + hh, z + hh * a1, wu + hh * b1, wr + hh * c1,
                                   thu + hh * d1, thr + hh * e1, mu, mr)
            a3, b3, c3, d3, e3 = f(t + hh, z + hh * a2, wu + hh * b2, wr + hh * c2,
                                   thu + hh * d2, thr + hh * e2, mu, mr)
            a4, b4, c4, d4, e4 = f(t + h, z + h * a3, wu + h * b3, wr + h * c3,
                                   thu + h * d3, thr + h * e3, mu, mr)
            z += h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            wu += h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            wr += h6 * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
            thu += h6 * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
            thr += h6 * (e1 + 2.0 * e2 + 2.0 * e3 + e4)
            t += h
        return z, wu, wr, thu, thr

    return step


def _plant_and_torques(flat):
    cfg = PlantConfig.from_flat(flat)
    plant = Plant(cfg)
    m = plant.measure()
    mu, mr = R2RModel(cfg.true).equilibrium_torques(m.tension, m.omega_u, m.omega_r)
    return plant, (m.tension, m.omega_u, m.omega_r, m.theta_u, m.theta_r), mu, mr


def _floor_check(flat, steps: int = 500) -> float:
    """Largest relative difference between the floor and ``Plant.step`` after ``steps``
    periods with the equilibrium torques (the floor must compute the same model)."""
    plant, state, mu, mr = _plant_and_torques(flat)
    floor = make_floor_step(flat)
    period = sample_period(flat["loop.rate_hz"])
    x = state
    for i in range(steps):
        plant.step(mu, mr)
        x = floor(x, i * period, mu, mr)
    m = plant.measure()
    ref = (m.tension, m.omega_u, m.omega_r, m.theta_u, m.theta_r)
    return max(abs(a - b) / max(abs(b), 1e-12) for a, b in zip(x, ref))


def _time_chunks(fn: Callable[[int], None], steps: int, chunk: int) -> List[float]:
    """Per-step times (s) of ``fn(chunk)`` calls, one value per chunk."""
    out = []
    pc = time.perf_counter
    for _ in range(max(1, steps // chunk)):
        t0 = pc()
        fn(chunk)
        out.append((pc() - t0) / chunk)
    return out


def _components(flat, steps: int) -> Dict[str, float]:
    """Mean microseconds per call of each part of the simulate() loop (same order)."""
    plant = Plant(PlantConfig.from_flat(flat))
    observer = make_observer(flat)
    controller = CascadedSMC.from_flat(flat)
    lim_u, lim_r = controller.torque_limits
    pc = time.perf_counter_ns
    acc = dict.fromkeys(("observer.update", "controller.compute", "plant.truth",
                         "plant.truth_inputs", "plant.step", "plant.measure"), 0)
    surfaces = None
    m = plant.measure()
    inputs = []
    for _ in range(steps):
        t0 = pc()
        e = observer.update(m, surfaces)
        t1 = pc()
        out = controller.compute(m, e)
        t2 = pc()
        plant.truth()                   # the plant node's path (one sample)
        t3 = pc()
        inputs.append(plant.truth_inputs())   # simulate()'s path (all samples after)
        acc["plant.truth_inputs"] += pc() - t3
        t3 = pc()
        surfaces = Surfaces(out.S_T, out.S_u, out.S_r, abs(out.torque_u_unclipped) > lim_u,
                            abs(out.torque_r_unclipped) > lim_r)
        t4 = pc()
        plant.step(out.torque_u, out.torque_r)
        t5 = pc()
        m = plant.measure()
        t6 = pc()
        acc["observer.update"] += t1 - t0
        acc["controller.compute"] += t2 - t1
        acc["plant.truth"] += t3 - t2
        acc["plant.step"] += t5 - t4
        acc["plant.measure"] += t6 - t5
    t0 = pc()
    plant.truth_columns(inputs)
    acc["plant.truth_columns"] = pc() - t0
    t0 = pc()
    for _ in range(steps):
        pc()
    timer = (pc() - t0) / steps
    out = {k: v / steps / 1e3 for k, v in acc.items()}
    out["timer_overhead_us"] = timer / 1e3
    return out


def _time_floor_and_plant(base: Dict[str, Any], floor: Callable, steps: int,
                          samples: Dict[str, List[float]]) -> Tuple[float, float]:
    """One round of the two floors (the bare RK4, then Plant.step) from the equilibrium:
    per-step times appended to ``samples``; returns the two medians of the round."""
    period = sample_period(base["loop.rate_hz"])
    plant, state, mu, mr = _plant_and_torques(base)
    box = {"x": state, "t": 0.0}

    def run_floor(n):
        x, t = box["x"], box["t"]
        for _ in range(n):
            x = floor(x, t, mu, mr)
            t += period
        box["x"], box["t"] = x, t

    def run_plant(n):
        step = plant.step
        for _ in range(n):
            step(mu, mr)

    f = _time_chunks(run_floor, steps, CHUNK)
    ps = _time_chunks(run_plant, steps, CHUNK)
    samples["floor"] += f
    samples["plant_step"] += ps
    return median(f), median(ps)


def _rates(per_step: List[float], kind: str) -> Dict[str, Any]:
    return {"steps_per_s_median": 1.0 / median(per_step),
            "step_us_median": 1e6 * median(per_step),
            "step_us_p99": 1e6 * percentile(per_step, 99),
            "n": len(per_step), "sample": kind}


def bench_core(cfg: Dict[str, Any]) -> Dict[str, Any]:
    duration, rounds = cfg["core_duration"], cfg["core_rounds"]
    flats = {obs: _paper_params(obs, **{"loop.duration": duration})
             for obs in ("none", "hgdob", "fuzzy")}
    base = flats["hgdob"]
    steps = int(round(duration * base["loop.rate_hz"]))
    floor = make_floor_step(base)
    samples: Dict[str, List[float]] = {"floor": [], "plant_step": []}
    sims: Dict[str, List[float]] = {obs: [] for obs in flats}
    per_round: Dict[str, List[float]] = {}
    comps: Dict[str, List[Dict[str, float]]] = {obs: [] for obs in flats}
    simulate(flats["hgdob"], loop__duration=0.05)  # warm-up (imports, caches)
    for rnd in range(rounds):
        f_med, ps_med = _time_floor_and_plant(base, floor, steps, samples)
        per_round.setdefault("plant_step_over_floor", []).append(ps_med / f_med)
        for obs, flat in flats.items():
            t0 = time.perf_counter()
            res = simulate(flat)
            dt = (time.perf_counter() - t0) / (len(res.t) - 1)
            sims[obs].append(dt)
            per_round.setdefault(f"loop_{obs}_over_floor", []).append(dt / f_med)
            per_round.setdefault(f"loop_{obs}_over_plant_step", []).append(dt / ps_med)
            comps[obs].append(_components(flat, min(steps, 1000)))
        log(f"core round {rnd + 1}/{rounds}: floor {1 / f_med:.0f}, Plant.step "
            f"{1 / ps_med:.0f}, simulate hgdob {1 / sims['hgdob'][-1]:.0f} steps/s")
    chunks = f"per-step time of {CHUNK}-step chunks"
    return {
        "steps_per_run": steps, "rounds": rounds, "substeps": int(base["plant.substeps"]),
        "rate_hz": base["loop.rate_hz"],
        "floor_vs_plant_max_rel_diff": _floor_check(base),
        "bare_rk4_floor": _rates(samples["floor"], chunks),
        "plant_step": _rates(samples["plant_step"], chunks),
        "full_loop": {obs: _rates(v, "per-step time of whole simulate() runs")
                      for obs, v in sims.items()},
        "ratios": {k: median(v) for k, v in per_round.items()},
        "components_us": {obs: {k: median([c[k] for c in v]) for k in v[0]}
                          for obs, v in comps.items()},
    }
