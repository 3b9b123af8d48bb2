"""Section 6, ``scale``: time and memory of recording and of analysis at two run lengths,
and the batch sweep's runs per second against its number of worker processes."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
from typing import Any, Dict, List, Sequence

from .. import sweep as S
from .core_speed import _paper_params
from .stack_runs import StackBench
from .stack_sections import _plant_counters
from .stats import CLK_TCK, log, machine_jiffies, median, proc_cpu, ratio


def _analyze(path: str, env: Dict[str, str]) -> Dict[str, Any]:
    """The analysis of the bag at ``path`` timed in a fresh process (analyze_child)."""
    proc = subprocess.run([sys.executable, "-m", "r2r_control.bench.analyze_child", path],
                          env=env, capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        raise RuntimeError(f"analysis of {path} failed: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _scale_entry(stack: StackBench, env: Dict[str, str], length: float) -> Dict[str, Any]:
    """A lockstep run of ``length`` s (the lockstep section's, when it had that length)
    and the analysis of its bag."""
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
    return entry


def _growth(a: Dict[str, Any], b: Dict[str, Any]) -> Dict[str, float]:
    return {
        # by samples: a run may end before its length (the unwind roll of the paper
        # scenario holds 528 m of web: at 1 m/s a run ends at t = 527.8 s)
        "length_ratio": b["samples"] / a["samples"],
        "requested_length_ratio": b["length_s"] / a["length_s"],
        "record_time_ratio": b["loop_s"] / a["loop_s"],
        "bag_size_ratio": ratio(b["bag_bytes"], a["bag_bytes"]),
        "recorder_peak_rss_ratio": ratio(b["recorder_maxrss_mb"], a["recorder_maxrss_mb"]),
        "recorder_cpu_ratio": ratio(b["recorder_cpu_total_s"], a["recorder_cpu_total_s"]),
        "analysis_time_ratio": b["analysis"]["load_run_s"] / a["analysis"]["load_run_s"],
        "analysis_peak_rss_ratio": b["analysis"]["rss_peak_mb"] / a["analysis"]["rss_peak_mb"],
    }


def bench_scale(stack: StackBench, cfg: Dict[str, Any], env: Dict[str, str],
                lengths: Sequence[float], sweep_workers: Sequence[int]) -> Dict[str, Any]:
    out: Dict[str, Any] = {"lengths_s": list(lengths)}
    rec: List[Dict[str, Any]] = []
    for length in lengths:
        entry = _scale_entry(stack, env, length)
        rec.append(entry)
        log(f"scale {length:g} s: {entry['cycles_per_s']:.0f} cycles/s, recorder peak "
            f"{entry['recorder_maxrss_mb']:.0f} MB, analysis "
            f"{entry['analysis']['load_run_s']:.2f} s "
            f"peak {entry['analysis']['rss_peak_mb']:.0f} MB")
    out["runs"] = rec
    out["growth"] = _growth(rec[0], rec[-1])
    out["sweep"] = bench_sweep(cfg, sweep_workers)
    return out


def _warm_worker(delay: float) -> int:
    from ..core import simulation  # noqa: F401 - in a pool worker: the import is the warm-up

    time.sleep(delay)
    return os.getpid()


def _time_pool(sets: List[Dict[str, Any]], pool, serial_rows: List[Dict[str, Any]]
               ) -> Dict[str, Any]:
    """One batch on a pool: its time, the CPU its workers and the machine got meanwhile,
    and whether its results equal the serial ones."""
    pids = list(getattr(pool, "_processes", {}) or {})
    cpu0 = [proc_cpu(pid) or 0.0 for pid in pids]
    m0 = machine_jiffies()
    t0 = time.perf_counter()
    rows = S.run_batch(sets, pool, batched=False)   # the pool scaling of single runs
    dt = time.perf_counter() - t0
    m1 = machine_jiffies()
    cpu1 = [proc_cpu(pid) or 0.0 for pid in pids]
    return {"machine": (m1[0] - m0[0]) / CLK_TCK / dt, "own": (sum(cpu1) - sum(cpu0)) / dt,
            "rate": len(sets) / dt,
            # workers kept busy: run time summed over the runs / batch time
            "busy": sum(r["wall_s"] for r in rows) / dt,
            "same": all(r["tension_rms"] == s["tension_rms"]
                        for r, s in zip(rows, serial_rows))}


def _pool_summary(rounds: List[Dict[str, Any]], first: List[Dict[str, Any]],
                  serial: List[float], pool_start: float) -> Dict[str, Any]:
    """Medians over the rounds of one pool; ratios per round to 1 worker and to serial."""
    rates = [x["rate"] for x in rounds]
    own = [x["own"] for x in rounds]
    machine = [x["machine"] for x in rounds]
    return {
        "runs_per_s": median(rates),
        "speedup_vs_1_worker": median([a / b["rate"] for a, b in zip(rates, first)]),
        "ratio_to_serial_in_process": median([a / b for a, b in zip(rates, serial)]),
        "busy_workers": median([x["busy"] for x in rounds]), "pool_start_s": pool_start,
        # CPU cores the workers got, and what the rest of the machine took meanwhile
        "workers_cpu_cores": median(own),
        "others_cpu_cores": median([max(0.0, m - o) for m, o in zip(machine, own)]),
        "runs_per_s_per_round": rates,
        "workers_cpu_cores_per_round": own, "results_equal_serial": all(x["same"] for x in rounds)}


def bench_sweep(cfg: Dict[str, Any], workers: Sequence[int]) -> Dict[str, Any]:
    """Runs/s of a batch on local pools of N workers against a serial loop in this
    process.  All pools are started (and warmed: every worker has imported the core)
    first; then each round runs the batch serially and on every pool, so that the
    machine's other load affects every N alike; medians over rounds, ratios per round."""
    n_runs, duration, rounds = cfg["sweep_runs"], cfg["sweep_duration"], cfg["sweep_rounds"]
    base = _paper_params("hgdob", **{"loop.duration": duration})
    values = [50.0 + 150.0 * i / max(n_runs - 1, 1) for i in range(n_runs)]
    sets = [{**base, "controller.k_T2": v} for v in values]
    out: Dict[str, Any] = {"runs": n_runs, "run_duration_s": duration, "rounds": rounds,
                           "cores": S.default_workers(), "workers": {}}
    serial: List[float] = []
    per_pool: Dict[int, List[Dict[str, Any]]] = {n: [] for n in workers}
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
                per_pool[n].append(_time_pool(sets, pools[n], serial_rows))
            log(f"sweep round {rnd + 1}/{rounds}: serial {serial[-1]:.2f} runs/s; "
                + ", ".join(f"{n} worker(s) {per_pool[n][-1]['rate']:.2f}" for n in workers))
    out["serial_in_process_runs_per_s"] = median(serial)
    for n in workers:
        out["workers"][str(n)] = _pool_summary(per_pool[n], per_pool[workers[0]], serial,
                                               pool_start[n])
    return out
