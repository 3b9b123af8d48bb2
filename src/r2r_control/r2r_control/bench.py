"""Benchmarks of the stack, each figure measured in this run next to its baseline.

Usage::

    python -m r2r_control.bench                 # full mode, about 15-20 minutes
    python -m r2r_control.bench --scale-lengths 30,300    # full, about 10 minutes
    python -m r2r_control.bench --short         # well under a minute (CI smoke run)
    python -m r2r_control.bench --short --json bench.json --sections core,transport

Prints a table (stdout), then the JSON document (stdout, and ``--json FILE``); progress
goes to stderr.  Machines are shared and noisy: every figure comes with its baseline
measured in the same run, as a ratio, with medians (and p99 where there is a
distribution); the load average before and after each section is in ``meta``.

Sections (``--sections``, default all):

``core``
    Steps per second of the closed loop ``core.simulation.simulate()`` (observers none /
    hgdob / fuzzy) against two floors measured in the same rounds: a bare RK4 of the
    same 5-state model in plain floats written inline here (checked against
    ``Plant.step``), and ``Plant.step`` alone.  Rounds interleave all cases; ratios are
    taken per round, then the median.  ``components`` times each call of the loop
    (observer.update, controller.compute, plant.step, plant.measure, and the ground
    truth: plant.truth per sample as the plant node computes it, plant.truth_inputs per
    sample plus plant.truth_columns over all samples after the loop, as simulate() does).
``transport``
    A ring of three processes (A -> B -> C -> A) relaying a one-label JointState with
    the stack's QoS (``QOS_CONTROL``): cycles/s, round trip p50/p99 and CPU per cycle of
    each process, with the EventsExecutor (the stack's), the SingleThreadedExecutor
    (known slow reference) and the EventsExecutor with ``/clock`` every 10 cycles and
    sim time in B and C (what the lockstep stack does with ``plant.clock_divider`` 10).
``lockstep``
    The full node stack (plant, observer, controller, recorder; the paper scenario with
    the HGDOB) in lockstep.  The nodes are started here with ``launcher.node_command``
    and the launcher's per-node overrides, so that their pids are known.  **Method:** a
    subscriber of the plant's latched ``/r2r/status`` in this process notes the wall
    time (monotonic) at which the ``running`` and the ``finished`` status arrive; the
    plant publishes both right at those events and both take the same path, so the
    delivery delay cancels; cycles/s = steps / (t_finished - t_running), start-up and
    shut-down excluded.  (The log times in the bag are sample stamps, not wall time.)
    The plant is started first and the other nodes once its latched ``waiting`` status
    has arrived here, so the watcher is matched before the plant can start running
    (``status_timing_ok``).  The status is latched with depth 1, so only its newest
    state is sure to arrive: when a short run was over before ``running`` got here (seen
    under SCHED_FIFO), the loop time is the end status's ``loop_wall_s`` (the plant's
    wall time since its first sample) and the steps its ``step`` (``timing`` says which).
    The CPU time of every node (``/proc/<pid>/stat`` utime + stime, also per thread)
    is read at both arrivals (without ``running``: at the first of the snapshots taken
    every 0.1 s that lies inside the loop): CPU cores used by each node during the loop
    and CPU microseconds per cycle; the machine's busy cores (``/proc/stat``) over the
    same interval say how much the other users of the machine took.  Ratio to the ring.
``realtime``
    The same stack in real time at 1 kHz and 2 kHz (``--short``: 1 kHz only): achieved
    rate, state-to-command latency p50/p99 and late-command fraction from the plant's
    final ``/r2r/status`` read from the bag, CPU per node.  With SCHED_FIFO only at
    ``realtime_fifo_rates`` (1 kHz): at a rate beyond the machine, real-time threads
    that never block leave the rest of the machine only the kernel's 5 % RT-throttling
    share, and a 10 s run at 2 kHz was seen to crawl for minutes.
``recording``
    From the runs above: recorded messages per second, the loss check (``complete``:
    the bag has one ``/r2r/measurement`` and one ``/r2r/truth`` per sample, the topics
    the plant publishes at every sample in both modes; ``every_topic_every_sample``
    also for commands, estimates and internals, which holds in lockstep; in real time
    the controller answers only the newest measurement), recorder CPU per message and
    bag size per minute of run (``bag_summary`` size scaled by the run length).
``scale``
    Time and memory of recording (a lockstep run, recorder peak RSS and CPU, bag size)
    and of analysis (``analysis.load_run`` incl. the metrics, in a fresh process: time
    and peak RSS) at two run lengths (``--short``: 2 s and 6 s; full: 60 s and 600 s,
    ``--scale-lengths``); and the batch sweep (``r2r_control.sweep``): runs per second
    against the number of worker processes N = 1, 2, 4, ... against a serial loop in
    this process.

Exit status: 0 when every section ran (a failed section is reported in the JSON under
its name with ``"error"``, and makes the exit status 1); 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import resource
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

from .core.metrics import percentile

SECTIONS = ("core", "transport", "lockstep", "realtime", "recording", "scale")
CLK_TCK = os.sysconf("SC_CLK_TCK")
SIGNAL_TOPICS = ("/r2r/measurement", "/r2r/command", "/r2r/disturbance_estimate",
                 "/r2r/controller/internals", "/r2r/truth")

#: Run lengths and repeats of the two modes.
MODES = {
    "short": {"core_duration": 1.0, "core_rounds": 3, "ring_seconds": 0.7, "ring_rounds": 1,
              "ring_configs": ("events", "single"), "lockstep_duration": 2.0,
              "realtime_duration": 1.0, "realtime_rates": (1000.0,),
              "realtime_priorities": (0, 50), "lockstep_priority": 50,
              "scale_lengths": (2.0, 6.0), "sweep_runs": 6, "sweep_duration": 1.0,
              "sweep_rounds": 1, "sweep_workers_max": 4},
    "full": {"core_duration": 5.0, "core_rounds": 7, "ring_seconds": 5.0, "ring_rounds": 3,
             "ring_configs": ("events", "single", "events_clock10"),
             "lockstep_duration": 10.0, "realtime_duration": 10.0,
             "realtime_rates": (1000.0, 2000.0), "realtime_priorities": (0, 50),
             "realtime_fifo_rates": (1000.0,), "lockstep_priority": 50,
             "scale_lengths": (60.0, 600.0), "sweep_runs": 16, "sweep_duration": 5.0,
             "sweep_rounds": 3, "sweep_workers_max": 8},
}


def _log(text: str) -> None:
    print(f"[bench] {text}", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------
# Statistics and /proc helpers
# ----------------------------------------------------------------------------------------

def median(values: Sequence[float]) -> float:
    return percentile(values, 50.0)


def _ratio(a: float, b: float) -> float:
    try:
        return a / b if b else float("nan")
    except TypeError:
        return float("nan")


def proc_cpu(pid: int) -> Optional[float]:
    """utime + stime of a process (all its threads), s; None if it is gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            fields = fh.read().rsplit(b")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def proc_threads(pid: int) -> Dict[int, Tuple[str, float]]:
    """``{tid: (thread name, utime + stime s)}`` of a process."""
    out: Dict[int, Tuple[str, float]] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/stat", "rb") as fh:
                raw = fh.read()
        except OSError:
            continue
        head, tail = raw.rsplit(b")", 1)
        name = head.split(b"(", 1)[1].decode("utf-8", "replace")
        fields = tail.split()
        out[int(tid)] = (name, (int(fields[11]) + int(fields[12])) / CLK_TCK)
    return out


def machine_jiffies() -> Tuple[int, int]:
    """(busy, total) jiffies of all CPUs since boot (``/proc/stat``)."""
    with open("/proc/stat", "r") as fh:
        parts = [int(x) for x in fh.readline().split()[1:]]
    idle = parts[3] + (parts[4] if len(parts) > 4 else 0)
    total = sum(parts[:8])
    return total - idle, total


def _thread_group(name: str, tid: int, pid: int) -> str:
    """Name of a thread's group: ``main`` (the Python thread) or the name without its
    trailing numbers (Fast DDS: ``dds.udp``, ``dds.shm``, ``dds.ev``...)."""
    if tid == pid:
        return "main"
    return re.sub(r"[.\-_]?\d+$", "", name) or name


def _rusage_dict(ru) -> Dict[str, float]:
    return {"cpu_total_s": ru.ru_utime + ru.ru_stime, "user_s": ru.ru_utime,
            "sys_s": ru.ru_stime, "maxrss_mb": ru.ru_maxrss / 1024.0,
            "voluntary_ctx_switches": ru.ru_nvcsw, "involuntary_ctx_switches": ru.ru_nivcsw}


def _loadavg() -> List[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:  # pragma: no cover
        return []


# ----------------------------------------------------------------------------------------
# Section 1: core
# ----------------------------------------------------------------------------------------

def _paper_params(observer: str, **overrides: Any) -> Dict[str, Any]:
    """The paper scenario (the built-in defaults) with an observer and saturation."""
    from .core import parameters as P

    return P.validate({**P.defaults(), "observer.type": observer,
                       "controller.switching": "saturation", **overrides})


def make_floor_step(flat: Dict[str, Any]) -> Callable:
    """A bare RK4 step of the plant's 5-state model in plain floats (no objects, no
    lists, derivative inlined as one local function): the floor under ``Plant.step``.

    Same model as ``core.plant.Plant`` (eqs. 1, 3, 17-20 with the slack rule and the
    Section 5 sinusoidal disturbances at every RK stage, true = nominal x mismatch),
    without the break / core / finite checks.  Returns ``step(state, t, M_u, M_r) ->
    state`` advancing one control period with ``plant.substeps`` RK4 steps.
    """
    from .core.model import R2RParameters
    from .core.plant import sample_period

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
    dist = []
    for ch in ("tension", "unwinder", "rewinder"):
        b = f"disturbance.{ch}"
        dist.append((flat[f"{b}.offset"], flat[f"{b}.amplitude"], flat[f"{b}.frequency"],
                     flat[f"{b}.phase"]))
    (To, Ta, Tw, Tp), (uo, ua, uw, up), (ro, ra, rw, rp) = dist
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
    from .core.model import R2RModel
    from .core.plant import Plant, PlantConfig

    cfg = PlantConfig.from_flat(flat)
    plant = Plant(cfg)
    m = plant.measure()
    mu, mr = R2RModel(cfg.true).equilibrium_torques(m.tension, m.omega_u, m.omega_r)
    return plant, (m.tension, m.omega_u, m.omega_r, m.theta_u, m.theta_r), mu, mr


def _floor_check(flat, steps: int = 500) -> float:
    """Largest relative difference between the floor and ``Plant.step`` after ``steps``
    periods with the equilibrium torques (the floor must compute the same model)."""
    from .core.plant import sample_period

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
    from .core.controller import CascadedSMC
    from .core.observers import Surfaces, make_observer
    from .core.plant import Plant, PlantConfig

    plant = Plant(PlantConfig.from_flat(flat))
    observer = make_observer(flat)
    controller = CascadedSMC.from_flat(flat)
    lim_u = getattr(controller, "_lim_u", flat["unwinder.torque_limit"])
    lim_r = getattr(controller, "_lim_r", flat["rewinder.torque_limit"])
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


def bench_core(cfg: Dict[str, Any]) -> Dict[str, Any]:
    from .core.plant import sample_period
    from .core.simulation import simulate

    duration, rounds = cfg["core_duration"], cfg["core_rounds"]
    flats = {obs: _paper_params(obs, **{"loop.duration": duration})
             for obs in ("none", "hgdob", "fuzzy")}
    base = flats["hgdob"]
    steps = int(round(duration * base["loop.rate_hz"]))
    period = sample_period(base["loop.rate_hz"])
    chunk = 50
    floor = make_floor_step(base)
    samples: Dict[str, List[float]] = {"floor": [], "plant_step": []}
    sims: Dict[str, List[float]] = {obs: [] for obs in flats}
    per_round: Dict[str, List[float]] = {}
    comps: Dict[str, List[Dict[str, float]]] = {obs: [] for obs in flats}
    simulate(flats["hgdob"], loop__duration=0.05)  # warm-up (imports, caches)
    for rnd in range(rounds):
        plant, state, mu, mr = _plant_and_torques(base)
        box = {"x": state, "t": 0.0}

        def run_floor(n, box=box):
            x, t = box["x"], box["t"]
            for _ in range(n):
                x = floor(x, t, mu, mr)
                t += period
            box["x"], box["t"] = x, t

        def run_plant(n, plant=plant):
            step = plant.step
            for _ in range(n):
                step(mu, mr)

        f = _time_chunks(run_floor, steps, chunk)
        ps = _time_chunks(run_plant, steps, chunk)
        samples["floor"] += f
        samples["plant_step"] += ps
        f_med, ps_med = median(f), median(ps)
        per_round.setdefault("plant_step_over_floor", []).append(ps_med / f_med)
        for obs, flat in flats.items():
            t0 = time.perf_counter()
            res = simulate(flat)
            dt = (time.perf_counter() - t0) / (len(res.t) - 1)
            sims[obs].append(dt)
            per_round.setdefault(f"loop_{obs}_over_floor", []).append(dt / f_med)
            per_round.setdefault(f"loop_{obs}_over_plant_step", []).append(dt / ps_med)
            comps[obs].append(_components(flat, min(steps, 1000)))
        _log(f"core round {rnd + 1}/{rounds}: floor {1 / f_med:.0f}, Plant.step "
             f"{1 / ps_med:.0f}, simulate hgdob {1 / sims['hgdob'][-1]:.0f} steps/s")

    def rates(per_step: List[float], kind: str) -> Dict[str, Any]:
        return {"steps_per_s_median": 1.0 / median(per_step),
                "step_us_median": 1e6 * median(per_step),
                "step_us_p99": 1e6 * percentile(per_step, 99),
                "n": len(per_step), "sample": kind}

    out: Dict[str, Any] = {
        "steps_per_run": steps, "rounds": rounds, "substeps": int(base["plant.substeps"]),
        "rate_hz": base["loop.rate_hz"],
        "floor_vs_plant_max_rel_diff": _floor_check(base),
        "bare_rk4_floor": rates(samples["floor"], f"per-step time of {chunk}-step chunks"),
        "plant_step": rates(samples["plant_step"], f"per-step time of {chunk}-step chunks"),
        "full_loop": {obs: rates(v, "per-step time of whole simulate() runs")
                      for obs, v in sims.items()},
        "ratios": {k: median(v) for k, v in per_round.items()},
        "components_us": {obs: {k: median([c[k] for c in v]) for k in v[0]}
                          for obs, v in comps.items()},
    }
    return out


# ----------------------------------------------------------------------------------------
# Section 2: transport ring
# ----------------------------------------------------------------------------------------

def ring_role_main(role: str, executor: str, seconds: float, clock_divider: int,
                   warmup: float = 0.3) -> int:
    """One process of the ring (``--ring-role``).  A publishes k on ring/ab, B answers on
    ring/bc, C on ring/ca, A publishes k+1 on receipt.  A prints ``START`` when its
    measuring window opens and ``RESULT {json}`` when it closes."""
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from .ros.node_runtime import (QOS_CONTROL, StackNode, labeled_vector, read_labeled,
                                   run_node, stamp_to_ns)

    sub_topic, pub_topic = {"A": ("ring/ca", "ring/ab"), "B": ("ring/ab", "ring/bc"),
                            "C": ("ring/bc", "ring/ca")}[role]
    clock = clock_divider > 0

    class RingNode(StackNode):
        def __init__(self):
            super().__init__(f"ring_{role.lower()}")
            self.pub = self.create_publisher(JointState, pub_topic, QOS_CONTROL)
            self.sub = self.create_subscription(JointState, sub_topic, self.on_msg, QOS_CONTROL)
            if role == "A":
                self.clock_pub = self.create_publisher(Clock, "/clock", 10) if clock else None
                self.k = 0
                self.t_first = None
                self.t0 = None
                self.k0 = 0
                self.t_send = 0.0
                self.rtts: List[float] = []
                self.kick = self.create_timer(0.2, lambda: self.send(0) if self.k == 0 else None)

        def send(self, k):
            stamp = k * 1_000_000
            if self.clock_pub is not None and k % clock_divider == 0:
                msg = Clock()
                msg.clock.sec, msg.clock.nanosec = divmod(stamp, 1_000_000_000)
                self.clock_pub.publish(msg)
            self.t_send = time.perf_counter()
            self.pub.publish(labeled_vector(stamp, ["k"], [float(k)]))

        def on_msg(self, msg):
            k = int(read_labeled(msg)["k"])
            if role != "A":
                self.pub.publish(labeled_vector(self.get_clock().now().nanoseconds
                                                if clock else stamp_to_ns(msg), ["k"], [k]))
                return
            if k != self.k:
                return  # an answer to a repeated kick-off sample
            now = time.perf_counter()
            if self.t_first is None:
                self.kick.cancel()
                self.t_first = now
            elif self.t0 is None and now - self.t_first > warmup:
                self.t0, self.k0 = now, k
                print("START", flush=True)
            elif self.t0 is not None:
                self.rtts.append(now - self.t_send)
                if now - self.t0 >= seconds:
                    cycles = k - self.k0
                    print("RESULT " + json.dumps({
                        "cycles_per_s": cycles / (now - self.t0), "cycles": cycles,
                        "window_s": now - self.t0,
                        "rtt_us_p50": 1e6 * percentile(self.rtts, 50),
                        "rtt_us_p99": 1e6 * percentile(self.rtts, 99),
                        "rtt_us_max": 1e6 * max(self.rtts)}), flush=True)
                    self.request_shutdown(0)
                    return
            self.k += 1
            self.send(self.k)

    sim = clock and role != "A"
    args = [sys.argv[0], "--ros-args", "-p", f"use_sim_time:={'true' if sim else 'false'}"]
    return run_node(RingNode, args, executor=executor)


def _stop_procs(procs: Sequence[subprocess.Popen], sig: int = signal.SIGINT,
                wait: float = 10.0) -> None:
    from .launcher import signal_and_wait

    for p in signal_and_wait(procs, sig, wait):
        p.kill()
        p.wait()


def run_ring(executor: str, clock_divider: int, seconds: float, env: Dict[str, str],
             log_dir: str) -> Dict[str, Any]:
    """Start B and C, then A; CPU of the three processes over A's measuring window."""
    cmd = [sys.executable, "-m", "r2r_control.bench", "--ring-executor", executor,
           "--ring-seconds", str(seconds), "--ring-clock-divider", str(clock_divider),
           "--ring-role"]
    os.makedirs(log_dir, exist_ok=True)
    logs = {r: open(os.path.join(log_dir, f"ring_{executor}_{clock_divider}_{r}.log"), "ab")
            for r in "ABC"}
    others = [subprocess.Popen(cmd + [r], env=env, stdout=logs[r], stderr=subprocess.STDOUT)
              for r in ("B", "C")]
    a = subprocess.Popen(cmd + ["A"], env=env, stdout=subprocess.PIPE, stderr=logs["A"],
                         text=True, bufsize=1)
    procs = {"A": a, "B": others[0], "C": others[1]}
    snaps: Dict[str, Dict[str, Optional[float]]] = {}
    result: Dict[str, Any] = {}
    deadline = time.monotonic() + seconds + 60.0
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([a.stdout], [], [], 0.5)
            if not ready:
                if a.poll() is not None:
                    break
                continue
            line = a.stdout.readline()
            if not line:
                break
            if line.startswith("START"):
                snaps["start"] = {n: proc_cpu(p.pid) for n, p in procs.items()}
                snaps["start_wall"] = time.monotonic()  # type: ignore[assignment]
            elif line.startswith("RESULT"):
                snaps["end"] = {n: proc_cpu(p.pid) for n, p in procs.items()}
                snaps["end_wall"] = time.monotonic()  # type: ignore[assignment]
                result = json.loads(line.split(" ", 1)[1])
                break
    finally:
        _stop_procs([a] + others)
        for f in logs.values():
            f.close()
    if not result:
        raise RuntimeError(f"ring ({executor}, clock divider {clock_divider}) gave no result")
    cycles = result["cycles"]
    cpu = {}
    for n in procs:
        s, e = snaps["start"].get(n), snaps["end"].get(n)
        if s is not None and e is not None:
            wall = snaps["end_wall"] - snaps["start_wall"]  # type: ignore[operator]
            cpu[n] = {"cpu_cores": (e - s) / wall, "cpu_us_per_cycle": 1e6 * (e - s) / cycles}
    result["cpu"] = cpu
    result.update(executor=executor, clock_divider=clock_divider)
    return result


def _message_costs() -> Dict[str, float]:
    """Microseconds of the Python-side message work of one node (no transport): build,
    serialize and deserialize the stack's messages (rclpy.serialization, no rclpy.init),
    against the stack's own codec of the serialized bytes (``ros.messages``: encode
    from a Measurement, decode with the layout and finiteness checks)."""
    import timeit

    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    from .core.controller import INTERNAL_LABELS
    from .core.plant import Measurement
    from .ros import messages
    from .ros.node_runtime import labeled_vector, make_joint_state, read_labeled

    names, vals = ["unwinder", "rewinder", "web"], [50.1, 10.2, 20.3]
    internals = [0.1] * len(INTERNAL_LABELS)
    msg = make_joint_state(1, names, vals, vals, vals)
    lab = labeled_vector(1, INTERNAL_LABELS, internals)
    raw, raw_lab = serialize_message(msg), serialize_message(lab)
    m = Measurement(1e-9, *(vals * 3))
    cases = {
        "make_joint_state_3x3": lambda: make_joint_state(1, names, vals, vals, vals),
        f"labeled_vector_{len(INTERNAL_LABELS)}": lambda: labeled_vector(1, INTERNAL_LABELS,
                                                                          internals),
        "read_labeled": lambda: read_labeled(lab),
        "serialize_3x3": lambda: serialize_message(msg),
        f"serialize_labeled_{len(INTERNAL_LABELS)}": lambda: serialize_message(lab),
        "deserialize_3x3": lambda: deserialize_message(raw, JointState),
        f"deserialize_labeled_{len(INTERNAL_LABELS)}": lambda: deserialize_message(raw_lab,
                                                                                 JointState),
        "codec_encode_3x3": lambda: messages.measurement_bytes(m, 1),
        "codec_decode_3x3": lambda: messages.measurement_from_msg(raw),
    }
    out = {}
    for name, fn in cases.items():
        times = timeit.repeat(fn, number=500, repeat=5)
        out[name] = 1e6 * median(times) / 500
    return out


RING_CONFIGS = (("events", "events", 0), ("single", "single", 0), ("events_clock10", "events", 10))


def bench_transport(cfg: Dict[str, Any], env: Dict[str, str], log_dir: str) -> Dict[str, Any]:
    """The ring configurations in interleaved rounds; medians over the rounds, ratios
    taken within each round."""
    seconds, rounds = cfg["ring_seconds"], cfg["ring_rounds"]
    out: Dict[str, Any] = {"message": "sensor_msgs/JointState, 1 label", "qos": "QOS_CONTROL "
                           "(reliable, volatile, keep_last 10)", "processes": 3,
                           "window_s": seconds, "rounds": rounds}
    configs = [c for c in RING_CONFIGS if c[0] in cfg["ring_configs"]]
    res: Dict[str, List[Dict[str, Any]]] = {k: [] for k, _e, _d in configs}
    for rnd in range(rounds):
        for key, executor, divider in configs:
            r = run_ring(executor, divider, seconds, env, log_dir)
            res[key].append(r)
            _log(f"ring {key} (round {rnd + 1}/{rounds}): {r['cycles_per_s']:.0f} cycles/s, "
                 f"rtt p50 {r['rtt_us_p50']:.0f} us p99 {r['rtt_us_p99']:.0f} us")
    for key, runs in res.items():
        entry: Dict[str, Any] = {"executor": runs[0]["executor"],
                                 "clock_divider": runs[0]["clock_divider"]}
        for k in ("cycles_per_s", "rtt_us_p50", "rtt_us_p99", "rtt_us_max"):
            entry[k] = median([r[k] for r in runs])
        entry["cycles_per_s_per_round"] = [r["cycles_per_s"] for r in runs]
        entry["cpu"] = {p: {k: median([r["cpu"][p][k] for r in runs if p in r["cpu"]])
                            for k in ("cpu_cores", "cpu_us_per_cycle")}
                        for p in runs[0]["cpu"]}
        out[key] = entry
    out["message_costs_us"] = _message_costs()
    out["ratios"] = {
        f"{key}_over_events": median([a["cycles_per_s"] / b["cycles_per_s"]
                                      for a, b in zip(res[key], res["events"])])
        for key in res if key != "events"}
    return out


# ----------------------------------------------------------------------------------------
# Node stack runs with pids, CPU and status timing
# ----------------------------------------------------------------------------------------

class StatusWatcher:
    """A node in this process that notes the wall time of each ``/r2r/status`` message."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(args=["r2r_bench", "--ros-args", "--disable-rosout-logs"],
                   context=self.context)
        self.node = rclpy.create_node("r2r_bench_status", context=self.context,
                                      enable_rosout=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def subscribe(self, callback: Callable[[float, Dict[str, Any]], None]):
        from std_msgs.msg import String

        from .ros.node_runtime import QOS_LATCHED
        from . import topics

        def on_msg(msg):
            now = time.monotonic()
            try:
                data = json.loads(msg.data)
            except ValueError:
                return
            callback(now, data)

        return self.node.create_subscription(String, topics.STATUS, on_msg, QOS_LATCHED)

    def unsubscribe(self, sub) -> None:
        self.node.destroy_subscription(sub)

    def spin(self, timeout: float) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def close(self) -> None:
        try:
            self.executor.shutdown()
            self.node.destroy_node()
        finally:
            self._rclpy.try_shutdown(context=self.context)


def _snapshot(pids: Dict[str, int]) -> Dict[str, Any]:
    snap: Dict[str, Any] = {"wall": time.monotonic(), "machine": machine_jiffies(),
                            "self_cpu": time.process_time(), "nodes": {}}
    for name, pid in pids.items():
        snap["nodes"][name] = {"cpu": proc_cpu(pid), "threads": proc_threads(pid)}
    return snap


#: s between the CPU snapshots taken while the plant's "running" status has not been seen
#: (a depth-1 latched status can skip it, see run_stack_measured); the newest ones kept.
SNAPSHOT_PERIOD = 0.1
SNAPSHOTS_KEPT = 600


def run_stack_measured(watcher: StatusWatcher, param_files: Sequence[str],
                       overrides: Dict[str, str], mode: str, bag: str, log_dir: str,
                       env: Dict[str, str], timeout: float) -> Dict[str, Any]:
    """Run the node stack as ``launcher.run_stack`` does (same commands and per-node
    overrides) and measure it: status arrival times, CPU per node and thread between the
    start of the loop and the end status, and each node's rusage at its exit.

    The plant's ``/r2r/status`` is latched with depth 1, so a reader is only sure to get
    the newest state: a short run can be over before the ``running`` status reached this
    process (seen under SCHED_FIFO: ``waiting`` then ``finished``).  Everything is
    therefore taken from the end status and the counters: the steps from its ``step``;
    the loop's wall time from the arrivals of ``running`` and of the end status when
    both were seen, else from the end status's ``loop_wall_s`` (the plant's own wall
    time since its first sample); the CPU from ``/proc`` snapshots at the ``running``
    arrival, or else at the first periodic snapshot (every SNAPSHOT_PERIOD s while
    ``running`` is unseen) inside the loop, over that snapshot's interval."""
    import collections

    from .launcher import NODES, node_command, node_overrides

    common = dict(overrides)
    common["loop.mode"] = mode
    os.makedirs(log_dir, exist_ok=True)
    procs: Dict[str, subprocess.Popen] = {}
    pids: Dict[str, int] = {}
    marks: Dict[str, Any] = {"statuses": []}
    periodic: "collections.deque" = collections.deque(maxlen=SNAPSHOTS_KEPT)

    def on_status(now: float, data: Dict[str, Any]) -> None:
        state = data.get("state")
        marks["statuses"].append((now, state, data.get("step")))
        if state == "running" and "running" not in marks and "end" not in marks:
            marks["running"] = _snapshot(pids)
        elif state in ("finished", "ended") and "end" not in marks:
            marks["end"] = _snapshot(pids)
            marks["end_status"] = data

    sub = watcher.subscribe(on_status)
    files = []
    exits: Dict[str, Dict[str, Any]] = {}
    t_start = time.monotonic()
    timed_out = False
    try:
        for node in NODES:
            out = open(os.path.join(log_dir, f"{node}.log"), "wb")
            files.append(out)
            cmd = node_command(node, param_files, node_overrides(node, bag, common, mode))
            procs[node] = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env)
            pids[node] = procs[node].pid
            if node == "plant":
                # Start the others only once this process hears the plant (its latched
                # "waiting" status): then the "running" status cannot arrive late.
                until = time.monotonic() + 30.0
                while not marks["statuses"] and time.monotonic() < until \
                        and procs[node].poll() is None:
                    watcher.spin(0.01)
                marks["plant_heard"] = time.monotonic()
        kill_at: Optional[float] = None
        next_snapshot = time.monotonic()
        while len(exits) < len(procs):
            watcher.spin(0.01)
            now = time.monotonic()
            if "running" not in marks and "end" not in marks and now >= next_snapshot:
                periodic.append(_snapshot(pids))
                next_snapshot = now + SNAPSHOT_PERIOD
            for name, p in procs.items():
                if name in exits:
                    continue
                if p.returncode is not None:  # reaped by poll() above: no rusage
                    exits[name] = {"exit_code": p.returncode, "exit_wall": time.monotonic()}
                    continue
                pid, status, ru = os.wait4(p.pid, os.WNOHANG)
                if pid:
                    code = os.waitstatus_to_exitcode(status)
                    p.returncode = code
                    exits[name] = {"exit_code": code, "exit_wall": time.monotonic(),
                                   **_rusage_dict(ru)}
            alive = [p for n, p in procs.items() if n not in exits]
            if kill_at is None:
                failed = [n for n, e in exits.items() if e["exit_code"] != 0]
                if failed or time.monotonic() - t_start > timeout:
                    timed_out = not failed
                    for p in alive:
                        p.send_signal(signal.SIGINT)
                    kill_at = time.monotonic() + 10.0
            elif time.monotonic() > kill_at:
                for p in alive:
                    p.kill()
    finally:
        watcher.spin(0.05)
        watcher.unsubscribe(sub)
        for p in procs.values():
            if p.returncode is None and p.poll() is None:
                p.kill()
                p.wait()
        for f in files:
            f.close()
    t_done = time.monotonic()
    res: Dict[str, Any] = {"mode": mode, "overrides": dict(common), "log_dir": log_dir,
                           "bag": bag, "timed_out": timed_out, "wall_total_s": t_done - t_start,
                           "exit_codes": {n: e["exit_code"] for n, e in exits.items()}}
    res["ok"] = not timed_out and all(e["exit_code"] == 0 for e in exits.values())
    states = [s for _t, s, _k in marks["statuses"]]
    res["status_sequence"] = states[:6] + (["..."] if len(states) > 6 else [])
    seen = [(s, k) for _t, s, k in marks["statuses"]][:8]
    if "end" not in marks:
        res["error"] = (f"the plant's end status (finished/ended) was not seen (statuses "
                        f"seen: {seen})")
        if not res["ok"]:
            res["error"] += f"; node exits {res['exit_codes']} (logs in {log_dir})"
        return res
    e = marks["end"]
    end_status = marks["end_status"]
    cycles = int(end_status.get("step", 0))
    if end_status.get("state") != "finished":
        res["error"] = (f"the run ended early: {end_status.get('reason') or 'no reason'} "
                        f"after {cycles} steps; node exits {res['exit_codes']} (logs in "
                        f"{log_dir})")
    if "running" in marks:
        r = marks["running"]
        loop_s = e["wall"] - r["wall"]
        res["timing"] = "status arrivals (running, end)"
        t_running = r["wall"]
    elif isinstance(end_status.get("loop_wall_s"), (int, float)):
        loop_s = float(end_status["loop_wall_s"])
        t_running = e["wall"] - loop_s
        inside = [snap for snap in periodic if snap["wall"] >= t_running]
        if not inside:
            res.setdefault("error", f"no CPU snapshot inside the {loop_s:.3f} s loop (the "
                                    f"'running' status was not seen: {seen})")
            return res
        r = inside[0]
        res["timing"] = ("end status loop_wall_s ('running' not seen); CPU from "
                         f"{e['wall'] - r['wall']:.3f} s of the loop")
    else:
        res["error"] = (f"the plant's 'running' status was not seen and its end status has "
                        f"no loop_wall_s (statuses seen: {seen})")
        return res
    # timing is sound when the watcher heard the plant wait before it ran
    res["status_timing_ok"] = bool(states) and states[0] == "waiting"
    cpu_s = e["wall"] - r["wall"]       # the interval of the CPU snapshots
    res.update(startup_s=t_running - t_start, loop_s=loop_s, cycles=cycles,
               plant_heard_s=marks.get("plant_heard", t_start) - t_start,
               samples=int(end_status.get("samples", cycles + 1)),
               cycles_per_s=cycles / loop_s if loop_s > 0 else float("nan"),
               end_status=end_status, cpu_interval_s=cpu_s,
               shutdown_s=max(x["exit_wall"] for x in exits.values()) - e["wall"])
    busy = (e["machine"][0] - r["machine"][0]) / CLK_TCK
    nodes: Dict[str, Any] = {}
    ours = 0.0
    for name in procs:
        c0, c1 = r["nodes"][name]["cpu"], e["nodes"][name]["cpu"]
        info: Dict[str, Any] = dict(exits.get(name, {}))
        info.pop("exit_wall", None)
        if c0 is not None and c1 is not None and cpu_s > 0:
            cpu = c1 - c0
            ours += cpu
            cores = cpu / cpu_s
            info.update(cpu_loop_s=cores * loop_s, cpu_cores=cores,
                        cpu_us_per_cycle=1e6 * cores * loop_s / max(cycles, 1))
            groups: Dict[str, float] = {}
            t0s, t1s = r["nodes"][name]["threads"], e["nodes"][name]["threads"]
            pid = pids[name]
            for tid, (tname, t1) in t1s.items():
                t0 = t0s.get(tid, (tname, 0.0))[1]
                g = _thread_group(tname, tid, pid)
                groups[g] = groups.get(g, 0.0) + (t1 - t0)
            info["threads_cpu_cores"] = {g: v / cpu_s for g, v in
                                         sorted(groups.items(), key=lambda kv: -kv[1]) if v > 0}
        nodes[name] = info
    res["nodes"] = nodes
    self_cpu = e["self_cpu"] - r["self_cpu"]
    span = cpu_s if cpu_s > 0 else float("nan")
    res["machine"] = {"busy_cores": busy / span, "stack_cores": ours / span,
                      "bench_process_cores": self_cpu / span,
                      "others_cores": max(0.0, busy - ours - self_cpu) / span,
                      "cores": os.cpu_count()}
    ranked = sorted(((n, v.get("cpu_cores", 0.0)) for n, v in nodes.items()),
                    key=lambda kv: -kv[1])
    res["busiest_node"] = ranked[0][0] if ranked else None
    return res


def _bag_report(bag: str, samples: int, run_s: float, loop_s: float) -> Dict[str, Any]:
    from . import bagio

    s = bagio.bag_summary(bag)
    counts = {t: s["topics"].get(t, {}).get("count", 0) for t in SIGNAL_TOPICS}
    # the plant publishes measurement and truth once per sample in both modes: fewer in
    # the bag is loss in transport or recorder; in real time the controller answers only
    # the newest measurement (older ones it skips by design), so commands may be fewer
    lossless = all(counts[t] == samples for t in ("/r2r/measurement", "/r2r/truth"))
    return {"messages": s["message_count"], "size_bytes": s["size_bytes"],
            "signal_counts": counts, "samples": samples,
            "complete": lossless,
            "every_topic_every_sample": all(c == samples for c in counts.values()),
            "commands_per_sample": counts["/r2r/command"] / max(samples, 1),
            "missing": {t: samples - c for t, c in counts.items() if c != samples},
            "messages_per_s": s["message_count"] / loop_s if loop_s > 0 else float("nan"),
            "messages_per_sample": s["message_count"] / max(samples, 1),
            "mib_per_min_of_run": s["size_bytes"] / 2**20 / run_s * 60.0 if run_s > 0
            else float("nan"),
            "bytes_per_sample": s["size_bytes"] / max(samples, 1)}


class StackBench:
    """Runs of the node stack for sections 3-6 (one status watcher for all)."""

    def __init__(self, workdir: str, env: Dict[str, str]):
        from .compare import default_scenario_file

        self.workdir = workdir
        self.env = env
        self.watcher: Optional[StatusWatcher] = None
        scenario = default_scenario_file()
        self.param_files = [scenario] if scenario else []
        hgdob = os.path.join(os.path.dirname(scenario), "paper_hgdob.yaml") if scenario else ""
        if hgdob and os.path.isfile(hgdob):
            self.param_files.append(hgdob)
            self.base_overrides: Dict[str, str] = {}
        else:
            self.base_overrides = {"observer.type": "hgdob", "controller.switching": "saturation"}
        self.runs: Dict[str, Dict[str, Any]] = {}
        self._n = 0

    def start_watcher(self) -> None:
        """Create the status watcher (early: its participant is then known to the DDS
        graph before the first plant starts)."""
        if self.watcher is None:
            self.watcher = StatusWatcher()

    def run(self, label: str, mode: str, duration: float, rate_hz: float = 1000.0,
            extra: Optional[Dict[str, str]] = None) -> Dict[str, Any]:
        self.start_watcher()
        self._n += 1
        name = f"{self._n:02d}_{label}"
        bag = os.path.join(self.workdir, "bags", name)
        os.makedirs(os.path.dirname(bag), exist_ok=True)
        overrides = {**self.base_overrides, "loop.duration": repr(float(duration)),
                     "loop.rate_hz": repr(float(rate_hz)), **(extra or {})}
        from .launcher import default_timeout

        timeout = default_timeout(duration, rate_hz) + 30.0
        res = run_stack_measured(self.watcher, self.param_files, overrides, mode, bag,
                                 os.path.join(self.workdir, "logs", name), self.env, timeout)
        res["duration"] = duration
        res["rate_hz"] = rate_hz
        if res.get("cycles") and os.path.isdir(bag):
            try:
                res["bag_report"] = _bag_report(bag, res["samples"], duration, res["loop_s"])
            except Exception as exc:  # noqa: BLE001
                res["bag_report"] = {"error": f"{type(exc).__name__}: {exc}"}
        self.runs[label] = res
        if "error" in res:
            raise RuntimeError(f"stack run {label}: {res['error']}")
        return res

    def close(self) -> None:
        if self.watcher is not None:
            self.watcher.close()
            self.watcher = None


def _node_table(res: Dict[str, Any]) -> Dict[str, Any]:
    keep = ("cpu_cores", "cpu_us_per_cycle", "cpu_total_s", "maxrss_mb",
            "involuntary_ctx_switches", "threads_cpu_cores")
    return {n: {k: v[k] for k in keep if k in v} for n, v in res.get("nodes", {}).items()}


def _plant_counters(res: Dict[str, Any]) -> Dict[str, int]:
    """Event counters of the plant's final status (re-sent samples in lockstep = a
    command that did not come within plant.resend_period)."""
    st = res.get("end_status", {})
    return {k: int(st.get(k, 0)) for k in ("resends", "ignored_commands", "late_commands",
                                              "stale_steps", "bad_commands")}


#: Which core calls each node makes per cycle (for the share of its CPU they take).
NODE_CORE_CALLS = {"plant": ("plant.step", "plant.truth", "plant.measure"),
                   "observer": ("observer.update",), "controller": ("controller.compute",)}


def bench_lockstep(stack: StackBench, cfg: Dict[str, Any],
                   transport: Optional[Dict[str, Any]],
                   core: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    res = stack.run("lockstep", "lockstep", cfg["lockstep_duration"])
    out = {"method": "cycles/s = steps / (arrival of the plant's 'finished' status - arrival "
                     "of its 'running' status) at a subscriber in the bench process, or / the "
                     "end status's loop_wall_s when 'running' was not seen; CPU from "
                     "/proc/<pid>/stat at the same two instants",
           "timing": res["timing"],
           "duration_s": res["duration"], "cycles": res["cycles"], "loop_s": res["loop_s"],
           "cycles_per_s": res["cycles_per_s"], "startup_s": res["startup_s"],
           "plant_heard_s": res["plant_heard_s"],
           "shutdown_s": res["shutdown_s"], "wall_total_s": res["wall_total_s"],
           "status_timing_ok": res["status_timing_ok"], "ok": res["ok"],
           "plant_counters": _plant_counters(res),
           "nodes": _node_table(res), "machine": res["machine"],
           "busiest_node": res["busiest_node"]}
    per_cycle = {n: v["cpu_us_per_cycle"] for n, v in res["nodes"].items()
                 if "cpu_us_per_cycle" in v}
    total = sum(per_cycle.values())
    cores = res["machine"]["cores"] or 1
    out["stack_cpu_us_per_cycle"] = total
    # if every core of the machine went to the stack and nothing waited: the CPU ceiling
    out["cpu_bound_cycles_per_s_est"] = cores * 1e6 / total if total else float("nan")
    out["ratio_to_cpu_bound_est"] = res["cycles_per_s"] / out["cpu_bound_cycles_per_s_est"]
    comps = (core or {}).get("components_us", {}).get("hgdob") if isinstance(core, dict) else None
    if comps:
        share = {}
        for node, calls in NODE_CORE_CALLS.items():
            us = sum(comps.get(c, 0.0) for c in calls)
            if node in per_cycle and per_cycle[node] > 0:
                share[node] = {"core_us_per_cycle": us, "node_cpu_us_per_cycle": per_cycle[node],
                               "core_share": us / per_cycle[node]}
        out["core_share_of_node_cpu"] = share
    if transport and "events" in transport:
        ring = transport["events"]
        out["ring_events_cycles_per_s"] = ring["cycles_per_s"]
        out["ratio_to_ring_events"] = res["cycles_per_s"] / ring["cycles_per_s"]
        if "events_clock10" in transport:
            out["ratio_to_ring_events_clock10"] = (
                res["cycles_per_s"] / transport["events_clock10"]["cycles_per_s"])
        out["cycle_us"] = 1e6 / res["cycles_per_s"]
        out["ring_cycle_us_p50"] = ring["rtt_us_p50"]
    prio = int(cfg.get("lockstep_priority", 0))
    if prio:
        # the same run with loop.realtime_priority: the chain is never kept waiting by
        # the recorder or by other processes of the machine
        fifo = stack.run(f"lockstep_fifo{prio}", "lockstep", cfg["lockstep_duration"],
                         extra={"loop.realtime_priority": str(prio)})
        key = f"fifo{prio}"
        out[key] = {"cycles_per_s": fifo["cycles_per_s"], "ok": fifo["ok"],
                    "timing": fifo["timing"],
                    "scheduling": fifo.get("end_status", {}).get("scheduling", "SCHED_OTHER"),
                    "over_normal": fifo["cycles_per_s"] / res["cycles_per_s"],
                    "nodes": _node_table(fifo), "machine": fifo["machine"]}
        if transport and "events" in transport:
            out[key]["ratio_to_ring_events"] = (fifo["cycles_per_s"]
                                                / transport["events"]["cycles_per_s"])
        _log(f"lockstep {key} ({out[key]['scheduling']}): {fifo['cycles_per_s']:.0f} cycles/s, "
             f"{out[key]['over_normal']:.2f} x normal scheduling")
    return out


def bench_realtime(stack: StackBench, cfg: Dict[str, Any]) -> Dict[str, Any]:
    from . import bagio, topics

    out: Dict[str, Any] = {}
    for priority in cfg["realtime_priorities"]:
        for rate in cfg["realtime_rates"]:
            if priority and rate not in cfg.get("realtime_fifo_rates", cfg["realtime_rates"]):
                continue        # SCHED_FIFO beyond the machine: see the module notes
            key = f"{int(rate)}hz" + (f"_fifo{priority}" if priority else "")
            res = stack.run(f"realtime_{key}", "realtime", cfg["realtime_duration"], rate,
                            extra={"loop.realtime_priority": str(int(priority))})
            statuses = bagio.read_strings(res["bag"], topics.STATUS)
            final = json.loads(statuses[-1][1]) if statuses else res["end_status"]
            steps = max(int(final.get("step", 0)), 1)
            out[key] = {
                "target_hz": rate, "duration_s": res["duration"],
                "realtime_priority": int(priority),
                "scheduling": final.get("scheduling", "SCHED_OTHER"),
                "achieved_rate_hz": final.get("achieved_rate_hz", float("nan")),
                "achieved_over_target": final.get("achieved_rate_hz", float("nan")) / rate,
                "late_fraction": final.get("late_fraction", float("nan")),
                "stale_fraction": int(final.get("stale_steps", 0)) / steps,
                "latency_ms_p50": final.get("latency_p50_ms", float("nan")),
                "latency_ms_p99": final.get("latency_p99_ms", float("nan")),
                "latency_p99_over_period": final.get("latency_p99_ms", float("nan")) * rate / 1e3,
                "status_from": "bag" if statuses else "watcher", "ok": res["ok"],
                "plant_counters": _plant_counters(res),
                "nodes": _node_table(res), "machine": res["machine"],
                "busiest_node": res["busiest_node"],
            }
            _log(f"realtime {key} ({out[key]['scheduling']}): achieved "
                 f"{out[key]['achieved_rate_hz']:.1f} Hz, late "
                 f"{100 * out[key]['late_fraction']:.2f} %, latency p50 "
                 f"{out[key]['latency_ms_p50']:.3f} ms p99 {out[key]['latency_ms_p99']:.3f} ms")
    return out


def bench_recording(stack: StackBench) -> Dict[str, Any]:
    out: Dict[str, Any] = {"per_run": {}}
    best = None
    for label in ("lockstep", "realtime_1000hz", "realtime_2000hz"):
        res = stack.runs.get(label)
        if not res or "bag_report" not in res or "error" in res["bag_report"]:
            continue
        rep = dict(res["bag_report"])
        rec = res["nodes"].get("recorder", {})
        rep["recorder_cpu_cores"] = rec.get("cpu_cores", float("nan"))
        rep["recorder_us_per_message"] = (1e6 * rec.get("cpu_loop_s", float("nan"))
                                          / max(rep["messages"], 1))
        # if the recorder had a whole core to itself (an extrapolation, not a measurement)
        rep["recorder_capacity_msgs_per_s_est"] = _ratio(rep["messages_per_s"],
                                                         rep["recorder_cpu_cores"])
        rep["recorder_maxrss_mb"] = rec.get("maxrss_mb", float("nan"))
        out["per_run"][label] = rep
        if rep["complete"] and (best is None or rep["messages_per_s"] > best[1]):
            best = (label, rep["messages_per_s"])
    if not out["per_run"]:
        raise RuntimeError("no stack run to report on (run the lockstep/realtime sections)")
    out["all_complete"] = all(r["complete"] for r in out["per_run"].values())
    out["max_lossless_messages_per_s"] = best[1] if best else float("nan")
    out["max_lossless_run"] = best[0] if best else None
    first = next(iter(out["per_run"].values()))
    out["mib_per_min_of_run_1khz"] = first["mib_per_min_of_run"]
    return out


# ----------------------------------------------------------------------------------------
# Section 6: scale
# ----------------------------------------------------------------------------------------

def analyze_bag_main(path: str) -> int:
    """``--analyze-bag PATH``: time and peak RSS of load_run (with the metrics) in this
    fresh process; prints one JSON line."""
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    from .analysis import load_run
    from .core.metrics import summarize

    t1 = time.perf_counter()
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    run = load_run(path)
    t2 = time.perf_counter()
    summarize(run)
    t3 = time.perf_counter()
    rss2 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"import_s": t1 - t0, "load_run_s": t2 - t1, "summarize_s": t3 - t2,
                      "samples": int(len(run.t)), "rss_start_mb": rss0 / 1024,
                      "rss_after_import_mb": rss1 / 1024, "rss_peak_mb": rss2 / 1024,
                      "rss_analysis_mb": (rss2 - rss1) / 1024,
                      # samples the bag lacks per topic (loss in recording)
                      "missing_samples": run.summary.get("missing_samples", {})}))
    return 0


def _analyze(path: str, env: Dict[str, str]) -> Dict[str, Any]:
    proc = subprocess.run([sys.executable, "-m", "r2r_control.bench", "--analyze-bag", path],
                          env=env, capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        raise RuntimeError(f"analysis of {path} failed: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def bench_scale(stack: StackBench, cfg: Dict[str, Any], env: Dict[str, str],
                lengths: Sequence[float], sweep_workers: Sequence[int]) -> Dict[str, Any]:
    out: Dict[str, Any] = {"lengths_s": list(lengths)}
    rec: List[Dict[str, Any]] = []
    for length in lengths:
        prev = stack.runs.get("lockstep")
        if prev and prev.get("duration") == length and "bag_report" in prev:
            res = prev
        else:
            res = stack.run(f"scale_{length:g}s", "lockstep", length)
        r = res["nodes"]["recorder"]
        rep = res.get("bag_report", {})
        entry = {"length_s": length, "samples": res["samples"], "loop_s": res["loop_s"],
                 "end_reason": res["end_status"].get("reason") or "",
                 "plant_counters": _plant_counters(res),
                 "cycles_per_s": res["cycles_per_s"], "complete": rep.get("complete"),
                 "startup_s": res["startup_s"],
                 "bag_bytes": rep.get("size_bytes"),
                 "recorder_maxrss_mb": r.get("maxrss_mb"),
                 "recorder_cpu_total_s": r.get("cpu_total_s"),
                 "plant_maxrss_mb": res["nodes"]["plant"].get("maxrss_mb"),
                 "bag": res["bag"]}
        entry["analysis"] = _analyze(res["bag"], env)
        rec.append(entry)
        _log(f"scale {length:g} s: {entry['cycles_per_s']:.0f} cycles/s, recorder peak "
             f"{entry['recorder_maxrss_mb']:.0f} MB, analysis "
             f"{entry['analysis']['load_run_s']:.2f} s "
             f"peak {entry['analysis']['rss_peak_mb']:.0f} MB")
    out["runs"] = rec
    a, b = rec[0], rec[-1]
    out["growth"] = {
        # by samples: a run may end before its length (the unwind roll of the paper
        # scenario holds 528 m of web: at 1 m/s a run ends at t = 527.8 s)
        "length_ratio": b["samples"] / a["samples"],
        "requested_length_ratio": b["length_s"] / a["length_s"],
        "record_time_ratio": b["loop_s"] / a["loop_s"],
        "bag_size_ratio": _ratio(b["bag_bytes"], a["bag_bytes"]),
        "recorder_peak_rss_ratio": _ratio(b["recorder_maxrss_mb"], a["recorder_maxrss_mb"]),
        "recorder_cpu_ratio": _ratio(b["recorder_cpu_total_s"], a["recorder_cpu_total_s"]),
        "analysis_time_ratio": b["analysis"]["load_run_s"] / a["analysis"]["load_run_s"],
        "analysis_peak_rss_ratio": b["analysis"]["rss_peak_mb"] / a["analysis"]["rss_peak_mb"],
    }
    out["sweep"] = bench_sweep(cfg, sweep_workers)
    return out


def _warm_worker(delay: float) -> int:
    from .core import simulation  # noqa: F401 - the import is the warm-up

    time.sleep(delay)
    return os.getpid()


def bench_sweep(cfg: Dict[str, Any], workers: Sequence[int]) -> Dict[str, Any]:
    """Runs/s of a batch on local pools of N workers against a serial loop in this
    process.  All pools are started (and warmed: every worker has imported the core)
    first; then each round runs the batch serially and on every pool, so that the
    machine's other load affects every N alike; medians over rounds, ratios per round."""
    import contextlib

    from . import sweep as S

    n_runs, duration, rounds = cfg["sweep_runs"], cfg["sweep_duration"], cfg["sweep_rounds"]
    base = _paper_params("hgdob", **{"loop.duration": duration})
    values = [50.0 + 150.0 * i / max(n_runs - 1, 1) for i in range(n_runs)]
    sets = [{**base, "controller.k_T2": v} for v in values]
    out: Dict[str, Any] = {"runs": n_runs, "run_duration_s": duration, "rounds": rounds,
                           "cores": S.default_workers(), "workers": {}}
    serial: List[float] = []
    rates: Dict[int, List[float]] = {n: [] for n in workers}
    busy: Dict[int, List[float]] = {n: [] for n in workers}
    same: Dict[int, bool] = {n: True for n in workers}
    machine: Dict[int, List[float]] = {n: [] for n in workers}
    own: Dict[int, List[float]] = {n: [] for n in workers}
    pool_start: Dict[int, float] = {}
    with contextlib.ExitStack() as stack:
        pools = {}
        for n in workers:
            t0 = time.perf_counter()
            pools[n] = stack.enter_context(S.open_executor(n))
            # one task per worker that imports the core and waits: all started and warm
            list(pools[n].map(_warm_worker, [0.2] * n))
            pool_start[n] = time.perf_counter() - t0
        for rnd in range(rounds):
            t0 = time.perf_counter()
            serial_rows = [S.run_one(p) for p in sets]
            serial.append(n_runs / (time.perf_counter() - t0))
            for n in workers:
                pids = list(getattr(pools[n], "_processes", {}) or {})
                cpu0 = [proc_cpu(pid) or 0.0 for pid in pids]
                m0 = machine_jiffies()
                t0 = time.perf_counter()
                rows = S.run_batch(sets, pools[n])
                dt = time.perf_counter() - t0
                m1 = machine_jiffies()
                cpu1 = [proc_cpu(pid) or 0.0 for pid in pids]
                machine[n].append((m1[0] - m0[0]) / CLK_TCK / dt)
                own[n].append((sum(cpu1) - sum(cpu0)) / dt)
                rates[n].append(n_runs / dt)
                # workers kept busy: run time summed over the runs / batch time
                busy[n].append(sum(r["wall_s"] for r in rows) / dt)
                same[n] = same[n] and all(r["tension_rms"] == s["tension_rms"]
                                          for r, s in zip(rows, serial_rows))
            _log(f"sweep round {rnd + 1}/{rounds}: serial {serial[-1]:.2f} runs/s; "
                 + ", ".join(f"{n} worker(s) {rates[n][-1]:.2f}" for n in workers))
    out["serial_in_process_runs_per_s"] = median(serial)
    first = workers[0]
    for n in workers:
        out["workers"][str(n)] = {
            "runs_per_s": median(rates[n]),
            "speedup_vs_1_worker": median([a / b for a, b in zip(rates[n], rates[first])]),
            "ratio_to_serial_in_process": median([a / b for a, b in zip(rates[n], serial)]),
            "busy_workers": median(busy[n]), "pool_start_s": pool_start[n],
            # CPU cores the workers got, and what the rest of the machine took meanwhile
            "workers_cpu_cores": median(own[n]),
            "others_cpu_cores": median([max(0.0, m - o) for m, o in zip(machine[n], own[n])]),
            "runs_per_s_per_round": rates[n],
            "workers_cpu_cores_per_round": own[n], "results_equal_serial": same[n]}
    return out


# ----------------------------------------------------------------------------------------
# Output
# ----------------------------------------------------------------------------------------

def _g(x: Any, fmt: str = ".3g") -> str:
    if isinstance(x, bool) or x is None:
        return str(x)
    if isinstance(x, (int, float)):
        if isinstance(x, float) and not math.isfinite(x):
            return "nan"
        return format(x, fmt)
    return str(x)


def table(doc: Dict[str, Any]) -> str:
    """The short human-readable table of the JSON document."""
    rows: List[Tuple[str, str, str, str, str]] = []

    def add(section, what, value, p99="", ratio=""):
        rows.append((section, what, value, p99, ratio))

    c = doc.get("core")
    if c and "error" not in c:
        fl = c["bare_rk4_floor"]
        add("core", f"bare float RK4 floor ({c['substeps']} substeps), steps/s",
            _g(fl["steps_per_s_median"], ".0f"), _g(fl["step_us_p99"], ".1f") + " us", "1 (floor)")
        ps = c["plant_step"]
        add("core", "Plant.step alone, steps/s", _g(ps["steps_per_s_median"], ".0f"),
            _g(ps["step_us_p99"], ".1f") + " us",
            f"{_g(c['ratios']['plant_step_over_floor'], '.2f')} x floor time")
        for obs, v in c["full_loop"].items():
            add("core", f"simulate() {obs}, steps/s", _g(v["steps_per_s_median"], ".0f"),
                _g(v["step_us_p99"], ".1f") + " us",
                f"{_g(c['ratios'][f'loop_{obs}_over_floor'], '.2f')} x floor, "
                f"{_g(c['ratios'][f'loop_{obs}_over_plant_step'], '.2f')} x Plant.step")
        comp = c["components_us"].get("hgdob", {})
        add("core", "hgdob loop parts, us/call", ", ".join(
            f"{k.split('.')[-1] if k.startswith('plant') else k.split('.')[0]} {v:.1f}"
            for k, v in comp.items() if k != "timer_overhead_us"),
            "truth: node per sample; truth_inputs + truth_columns: simulate()")
    t = doc.get("transport")
    if t and "error" not in t:
        for key in ("events", "single", "events_clock10"):
            if key in t:
                v = t[key]
                ratio = "1 (transport floor)" if key == "events" else \
                    f"{_g(v['cycles_per_s'] / t['events']['cycles_per_s'], '.2f')} x events"
                add("transport", f"3-process ring {key}, cycles/s",
                    _g(v["cycles_per_s"], ".0f"),
                    f"rtt p50 {_g(v['rtt_us_p50'], '.0f')} / p99 {_g(v['rtt_us_p99'], '.0f')} us",
                    ratio)
        mc = t.get("message_costs_us")
        if mc:
            short = {"make_joint_state_3x3": "build", "serialize_3x3": "serialize",
                     "deserialize_3x3": "deserialize"}
            add("transport", "JointState 3x3 Python work, us/call",
                ", ".join(f"{short[k]} {v:.1f}" for k, v in mc.items() if k in short),
                "(in process, rclpy)")
            if "codec_encode_3x3" in mc:
                rclpy_cost = mc["make_joint_state_3x3"] + mc["serialize_3x3"]
                add("transport", "same with the stack's codec (nodes), us/call",
                    f"encode {mc['codec_encode_3x3']:.1f}, decode {mc['codec_decode_3x3']:.1f}",
                    "(in process)",
                    f"{_g(rclpy_cost / mc['codec_encode_3x3'], '.0f')} x / "
                    f"{_g(mc['deserialize_3x3'] / mc['codec_decode_3x3'], '.0f')} x faster")
    lk = doc.get("lockstep")
    if lk and "error" not in lk:
        add("lockstep", f"node stack (4 nodes, {lk['cycles']} steps), cycles/s",
            _g(lk["cycles_per_s"], ".0f"), "",
            f"{_g(lk.get('ratio_to_ring_events'), '.2f')} x ring events")
        for key in [k for k in lk if k.startswith("fifo")]:
            v = lk[key]
            add("lockstep", f"same with loop.realtime_priority ({v['scheduling']})",
                _g(v["cycles_per_s"], ".0f"), f"{_g(v['over_normal'], '.2f')} x normal",
                f"{_g(v.get('ratio_to_ring_events'), '.2f')} x ring events")
        cpu = ", ".join(f"{n} {_g(v.get('cpu_cores'), '.2f')}" for n, v in lk["nodes"].items())
        add("lockstep", "CPU cores per node during the loop", cpu, "",
            f"machine busy {_g(lk['machine']['busy_cores'], '.2f')} of "
            f"{lk['machine']['cores']}, others {_g(lk['machine']['others_cores'], '.2f')}")
        add("lockstep", "CPU us per cycle per node", ", ".join(
            f"{n} {_g(v.get('cpu_us_per_cycle'), '.0f')}" for n, v in lk["nodes"].items()),
            f"sum {_g(lk['stack_cpu_us_per_cycle'], '.0f')} us",
            f"{_g(lk['ratio_to_cpu_bound_est'], '.2f')} x CPU-bound ceiling "
            f"{_g(lk['cpu_bound_cycles_per_s_est'], '.0f')}/s")
        if lk.get("core_share_of_node_cpu"):
            add("lockstep", "core math share of node CPU", ", ".join(
                f"{n} {100 * v['core_share']:.0f} %"
                for n, v in lk["core_share_of_node_cpu"].items()))
    rt = doc.get("realtime")
    if rt and "error" not in rt:
        for key, v in rt.items():
            add("realtime", f"{key} ({v.get('scheduling', 'SCHED_OTHER')}): achieved Hz, late",
                f"{_g(v['achieved_rate_hz'], '.1f')}, late {_g(100 * v['late_fraction'], '.2f')} %",
                f"latency p50 {_g(v['latency_ms_p50'], '.3f')} / p99 "
                f"{_g(v['latency_ms_p99'], '.3f')} ms",
                f"{_g(v['achieved_over_target'], '.3f')} x target")
            add("realtime", f"{key}: CPU cores per node", ", ".join(
                f"{n} {_g(x.get('cpu_cores'), '.2f')}" for n, x in v["nodes"].items()))
    rc = doc.get("recording")
    if rc and "error" not in rc:
        for label, v in rc["per_run"].items():
            lost = v["missing"].get("/r2r/measurement", 0)
            add("recording", f"{label}: msgs/s, lossless",
                f"{_g(v['messages_per_s'], '.0f')}, " + (
                    "yes" if v["complete"] else
                    f"NO: {lost} of {v['samples']} measurements lost"),
                f"recorder {_g(v['recorder_cpu_cores'], '.2f')} cores, "
                f"{_g(v['recorder_us_per_message'], '.0f')} us/msg",
                f"{_g(v['mib_per_min_of_run'], '.1f')} MiB/min of run")
    sc = doc.get("scale")
    if sc and "error" not in sc:
        for r in sc["runs"]:
            a = r["analysis"]
            add("scale", f"{r['samples'] - 1} steps run: record s, recorder MB; analysis s, MB",
                f"{_g(r['loop_s'], '.1f')} s, {_g(r['recorder_maxrss_mb'], '.0f')} MB; "
                f"{_g(a['load_run_s'], '.2f')} s, {_g(a['rss_peak_mb'], '.0f')} MB",
                f"bag {_g(r['bag_bytes'] / 2**20, '.1f')} MiB")
        g = sc["growth"]
        add("scale", f"growth for {_g(g['length_ratio'], '.2f')} x samples",
            f"record time {_g(g['record_time_ratio'], '.2f')} x, recorder RSS "
            f"{_g(g['recorder_peak_rss_ratio'], '.2f')} x, bag {_g(g['bag_size_ratio'], '.2f')} x",
            f"analysis time {_g(g['analysis_time_ratio'], '.2f')} x, RSS "
            f"{_g(g['analysis_peak_rss_ratio'], '.2f')} x")
        sw = sc["sweep"]
        for n, v in sw["workers"].items():
            add("scale", f"sweep {sw['runs']} x {sw['run_duration_s']:g} s runs, {n} worker(s)",
                f"{_g(v['runs_per_s'], '.2f')} runs/s",
                f"workers got {_g(v.get('workers_cpu_cores'), '.2f')} cores, others "
                f"{_g(v.get('others_cpu_cores'), '.2f')}",
                f"{_g(v['speedup_vs_1_worker'], '.2f')} x 1 worker, "
                f"{_g(v['ratio_to_serial_in_process'], '.2f')} x serial")
    for s in SECTIONS:
        if s in doc and isinstance(doc[s], dict) and "error" in doc[s]:
            add(s, "FAILED", doc[s]["error"].splitlines()[0][:100])
    head = ("section", "what", "median / value", "p99 / detail", "vs baseline")
    widths = [max(len(r[i]) for r in rows + [head]) for i in range(5)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    return "\n".join(lines)


def _child_env(domain: int) -> Dict[str, str]:
    import r2r_control

    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    pkg_parent = os.path.dirname(os.path.dirname(os.path.abspath(r2r_control.__file__)))
    parts = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    if pkg_parent not in parts:
        parts.insert(0, pkg_parent)
    env["PYTHONPATH"] = os.pathsep.join(parts)
    return env


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="bench", description=__doc__.split("\n")[0])
    parser.add_argument("--short", action="store_true", help="CI-sized run (well under a minute)")
    parser.add_argument("--json", default=None, metavar="FILE", help="also write the JSON here")
    parser.add_argument("--sections", default=",".join(SECTIONS),
                        help=f"comma-separated subset of {','.join(SECTIONS)}")
    parser.add_argument("--scale-lengths", default=None, metavar="S1,S2",
                        help="run lengths of the scale section, s (default: 2,6 short; 60,600)")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS_DOMAIN_ID of the benchmark's processes (default: the "
                             "environment's, else 101 + pid %% 100)")
    parser.add_argument("--workdir", default=None,
                        help="keep bags and logs here (default: a temporary folder, removed)")
    # internal: the processes of the ring and of the analysis measurement
    parser.add_argument("--ring-role", choices=("A", "B", "C"), help=argparse.SUPPRESS)
    parser.add_argument("--ring-executor", default="events", help=argparse.SUPPRESS)
    parser.add_argument("--ring-seconds", type=float, default=1.0, help=argparse.SUPPRESS)
    parser.add_argument("--ring-clock-divider", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--analyze-bag", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.ring_role:
        return ring_role_main(args.ring_role, args.ring_executor, args.ring_seconds,
                              args.ring_clock_divider)
    if args.analyze_bag:
        return analyze_bag_main(args.analyze_bag)

    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown:
        parser.error(f"unknown section(s) {unknown}; expected {', '.join(SECTIONS)}")
    mode = "short" if args.short else "full"
    cfg = dict(MODES[mode])
    lengths = cfg["scale_lengths"]
    if args.scale_lengths:
        try:
            lengths = tuple(float(x) for x in args.scale_lengths.split(","))
        except ValueError:
            parser.error("--scale-lengths needs numbers, e.g. 60,600")
        if len(lengths) < 2 or any(x <= 0 for x in lengths):
            parser.error("--scale-lengths needs at least two positive lengths")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    sweep_workers = [n for n in (1, 2, 4, 8, 16) if n <= cfg["sweep_workers_max"]]

    if args.domain_id is not None:
        domain = args.domain_id
    elif os.environ.get("ROS_DOMAIN_ID"):
        domain = int(os.environ["ROS_DOMAIN_ID"])
    else:
        domain = 101 + os.getpid() % 100
    os.environ["ROS_DOMAIN_ID"] = str(domain)          # for the status watcher
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    workdir = args.workdir or tempfile.mkdtemp(prefix="r2r_bench_")
    os.makedirs(workdir, exist_ok=True)
    os.environ.setdefault("ROS_LOG_DIR", os.path.join(workdir, "ros_log"))
    env = _child_env(domain)

    t_start = time.monotonic()
    doc: Dict[str, Any] = {"meta": {
        "mode": mode, "sections": sections, "python": sys.version.split()[0],
        "cores": cores, "ros_domain_id": domain, "workdir": workdir if args.workdir else None,
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "config": {k: list(v) if isinstance(v, tuple) else v for k, v in cfg.items()},
        "scale_lengths": list(lengths), "loadavg": {}, "section_s": {}}}
    failed = []
    stack = StackBench(workdir, env)

    def section(name: str, fn: Callable[[], Dict[str, Any]]) -> None:
        if name not in sections:
            return
        _log(f"--- {name} (load average {_loadavg()})")
        doc["meta"]["loadavg"][name] = {"before": _loadavg()}
        t0 = time.monotonic()
        try:
            doc[name] = fn()
        except Exception as exc:  # noqa: BLE001 - report and go on with the other sections
            failed.append(name)
            doc[name] = {"error": f"{type(exc).__name__}: {exc}",
                         "traceback": traceback.format_exc()}
            _log(f"{name} FAILED: {exc}")
        doc["meta"]["section_s"][name] = time.monotonic() - t0
        doc["meta"]["loadavg"][name]["after"] = _loadavg()

    try:
        if set(sections) & {"lockstep", "realtime", "recording", "scale"}:
            stack.start_watcher()
        section("core", lambda: bench_core(cfg))
        section("transport", lambda: bench_transport(cfg, env, os.path.join(workdir, "logs")))
        section("lockstep", lambda: bench_lockstep(stack, cfg, doc.get("transport"),
                                                   doc.get("core")))
        section("realtime", lambda: bench_realtime(stack, cfg))
        section("recording", lambda: bench_recording(stack))
        section("scale", lambda: bench_scale(stack, cfg, env, lengths, sweep_workers))
    finally:
        stack.close()
        if not args.workdir:
            shutil.rmtree(workdir, ignore_errors=True)
    doc["meta"]["total_s"] = time.monotonic() - t_start
    from .core.metrics import json_safe

    text = json.dumps(json_safe(doc), indent=1)
    print(table(doc))
    print()
    print(text)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
