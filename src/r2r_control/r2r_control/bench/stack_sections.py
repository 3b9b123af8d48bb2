"""Sections 3-5 (``lockstep``, ``realtime``, ``recording``): the node stack in lockstep
and in real time, and what its recorder wrote (see the package notes for the method)."""

from __future__ import annotations

import json
from typing import Any, Dict, Optional

from ..dataio import bagio, topics
from .stack_runs import StackBench
from .stats import log, ratio

#: Which core calls each node makes per cycle (for the share of its CPU they take).
NODE_CORE_CALLS = {"plant": ("plant.step", "plant.truth", "plant.measure"),
                   "observer": ("observer.update",), "controller": ("controller.compute",)}

LOCKSTEP_METHOD = ("cycles/s = steps / (arrival of the plant's 'finished' status - arrival "
                   "of its 'running' status) at a subscriber in the bench process, or / the "
                   "end status's loop_wall_s when 'running' was not seen; CPU from "
                   "/proc/<pid>/stat at the same two instants")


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


def _lockstep_cpu(out: Dict[str, Any], res: Dict[str, Any],
                  core: Optional[Dict[str, Any]]) -> None:
    """CPU per cycle of the stack, its CPU-bound ceiling and the share of each node's
    CPU that the core's calls take (from the ``core`` section's components)."""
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


def _lockstep_vs_ring(out: Dict[str, Any], res: Dict[str, Any],
                      transport: Optional[Dict[str, Any]]) -> None:
    if transport and "events" in transport:
        ring = transport["events"]
        out["ring_events_cycles_per_s"] = ring["cycles_per_s"]
        out["ratio_to_ring_events"] = res["cycles_per_s"] / ring["cycles_per_s"]
        if "events_clock10" in transport:
            out["ratio_to_ring_events_clock10"] = (
                res["cycles_per_s"] / transport["events_clock10"]["cycles_per_s"])
        out["cycle_us"] = 1e6 / res["cycles_per_s"]
        out["ring_cycle_us_p50"] = ring["rtt_us_p50"]


def _lockstep_fifo(stack: StackBench, cfg: Dict[str, Any], prio: int, res: Dict[str, Any],
                   transport: Optional[Dict[str, Any]]) -> Dict[str, Any]:
    """The same run with loop.realtime_priority: the chain is never kept waiting by the
    recorder or by other processes of the machine."""
    fifo = stack.run(f"lockstep_fifo{prio}", "lockstep", cfg["lockstep_duration"],
                     extra={"loop.realtime_priority": str(prio)})
    entry = {"cycles_per_s": fifo["cycles_per_s"], "ok": fifo["ok"],
             "timing": fifo["timing"],
             "scheduling": fifo.get("end_status", {}).get("scheduling", "SCHED_OTHER"),
             "over_normal": fifo["cycles_per_s"] / res["cycles_per_s"],
             "nodes": _node_table(fifo), "machine": fifo["machine"]}
    if transport and "events" in transport:
        entry["ratio_to_ring_events"] = (fifo["cycles_per_s"]
                                         / transport["events"]["cycles_per_s"])
    log(f"lockstep fifo{prio} ({entry['scheduling']}): {fifo['cycles_per_s']:.0f} cycles/s, "
        f"{entry['over_normal']:.2f} x normal scheduling")
    return entry


def bench_lockstep(stack: StackBench, cfg: Dict[str, Any],
                   transport: Optional[Dict[str, Any]],
                   core: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    res = stack.run("lockstep", "lockstep", cfg["lockstep_duration"])
    out = {"method": LOCKSTEP_METHOD,
           "timing": res["timing"],
           "duration_s": res["duration"], "cycles": res["cycles"], "loop_s": res["loop_s"],
           "cycles_per_s": res["cycles_per_s"], "startup_s": res["startup_s"],
           "plant_heard_s": res["plant_heard_s"],
           "shutdown_s": res["shutdown_s"], "wall_total_s": res["wall_total_s"],
           "status_timing_ok": res["status_timing_ok"], "ok": res["ok"],
           "plant_counters": _plant_counters(res),
           "nodes": _node_table(res), "machine": res["machine"],
           "busiest_node": res["busiest_node"]}
    _lockstep_cpu(out, res, core)
    _lockstep_vs_ring(out, res, transport)
    prio = int(cfg.get("lockstep_priority", 0))
    if prio:
        out[f"fifo{prio}"] = _lockstep_fifo(stack, cfg, prio, res, transport)
    return out


def _realtime_entry(res: Dict[str, Any], rate: float, priority: int) -> Dict[str, Any]:
    """The figures of one real-time run, from the plant's final status in the bag (else
    the one the watcher got)."""
    statuses = bagio.read_strings(res["bag"], topics.STATUS)
    final = json.loads(statuses[-1][1]) if statuses else res["end_status"]
    steps = max(int(final.get("step", 0)), 1)
    return {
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


def bench_realtime(stack: StackBench, cfg: Dict[str, Any]) -> Dict[str, Any]:
    out: Dict[str, Any] = {}
    for priority in cfg["realtime_priorities"]:
        for rate in cfg["realtime_rates"]:
            if priority and rate not in cfg.get("realtime_fifo_rates", cfg["realtime_rates"]):
                continue        # SCHED_FIFO beyond the machine: see the package notes
            key = f"{int(rate)}hz" + (f"_fifo{priority}" if priority else "")
            res = stack.run(f"realtime_{key}", "realtime", cfg["realtime_duration"], rate,
                            extra={"loop.realtime_priority": str(int(priority))})
            out[key] = _realtime_entry(res, rate, priority)
            log(f"realtime {key} ({out[key]['scheduling']}): achieved "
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
        rep["recorder_capacity_msgs_per_s_est"] = ratio(rep["messages_per_s"],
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
