"""Runs of the node stack with pids, CPU and status timing, for the sections
``lockstep``, ``realtime``, ``recording`` and ``scale`` (see the package notes for the
method).

rclpy and the message types are imported in :class:`StatusWatcher` only: a benchmark of
the ``core`` or ``transport`` section alone (and ``--help``) does not start ROS here."""

from __future__ import annotations

import collections
import json
import os
import signal
import subprocess
import time
from typing import Any, Callable, Deque, Dict, List, Optional, Sequence, Tuple

from ..compare import default_scenario_file
from ..dataio import bagio, topics
from ..launcher import NODES, default_timeout, node_command, node_overrides
from .stats import CLK_TCK, machine_jiffies, proc_cpu, proc_threads, rusage_dict, thread_group

SIGNAL_TOPICS = ("/r2r/measurement", "/r2r/command", "/r2r/disturbance_estimate",
                 "/r2r/controller/internals", "/r2r/truth")

#: s between the CPU snapshots taken while the plant's "running" status has not been seen
#: (a depth-1 latched status can skip it, see run_stack_measured); the newest ones kept.
SNAPSHOT_PERIOD = 0.1
SNAPSHOTS_KEPT = 600


class StatusWatcher:
    """A node in this process that notes the wall time of each ``/r2r/status`` message."""

    def __init__(self) -> None:
        import rclpy  # ROS only for the stack sections: see the module notes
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
        from std_msgs.msg import String  # a ROS message type: see the module notes

        from ..ros.node_runtime import QOS_LATCHED  # imports rclpy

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


class _StackRun:
    """The node processes of one measured run and what was noted about them: status
    arrivals (``marks``: every status, CPU snapshots at ``running`` and at the end),
    periodic CPU snapshots while ``running`` is unseen, and each node's exit."""

    def __init__(self) -> None:
        self.procs: Dict[str, subprocess.Popen] = {}
        self.pids: Dict[str, int] = {}
        self.marks: Dict[str, Any] = {"statuses": []}
        self.periodic: Deque[Dict[str, Any]] = collections.deque(maxlen=SNAPSHOTS_KEPT)
        self.exits: Dict[str, Dict[str, Any]] = {}
        self.files: List[Any] = []

    def on_status(self, now: float, data: Dict[str, Any]) -> None:
        marks = self.marks
        state = data.get("state")
        marks["statuses"].append((now, state, data.get("step")))
        if state == "running" and "running" not in marks and "end" not in marks:
            marks["running"] = _snapshot(self.pids)
        elif state in ("finished", "ended") and "end" not in marks:
            marks["end"] = _snapshot(self.pids)
            marks["end_status"] = data

    def start(self, watcher: StatusWatcher, param_files: Sequence[str],
              common: Dict[str, str], mode: str, bag: str, log_dir: str,
              env: Dict[str, str]) -> None:
        """Start the nodes in launcher order, the others only once the plant is heard."""
        for node in NODES:
            out = open(os.path.join(log_dir, f"{node}.log"), "wb")
            self.files.append(out)
            cmd = node_command(node, param_files, node_overrides(node, bag, common, mode))
            proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env)
            self.procs[node] = proc
            self.pids[node] = proc.pid
            if node == "plant":
                # Start the others only once this process hears the plant (its latched
                # "waiting" status): then the "running" status cannot arrive late.
                until = time.monotonic() + 30.0
                while not self.marks["statuses"] and time.monotonic() < until \
                        and proc.poll() is None:
                    watcher.spin(0.01)
                self.marks["plant_heard"] = time.monotonic()

    def reap(self) -> None:
        """Note the exit (with its rusage) of every node that has exited."""
        for name, p in self.procs.items():
            if name in self.exits:
                continue
            if p.returncode is not None:  # reaped by poll() above: no rusage
                self.exits[name] = {"exit_code": p.returncode, "exit_wall": time.monotonic()}
                continue
            pid, status, ru = os.wait4(p.pid, os.WNOHANG)
            if pid:
                code = os.waitstatus_to_exitcode(status)
                p.returncode = code
                self.exits[name] = {"exit_code": code, "exit_wall": time.monotonic(),
                                    **rusage_dict(ru)}

    def supervise(self, watcher: StatusWatcher, t_start: float, timeout: float) -> bool:
        """Spin the watcher until every node has exited; SIGINT to all when one failed
        or at the timeout, SIGKILL 10 s later.  True when the timeout struck."""
        timed_out = False
        kill_at: Optional[float] = None
        next_snapshot = time.monotonic()
        while len(self.exits) < len(self.procs):
            watcher.spin(0.01)
            now = time.monotonic()
            if "running" not in self.marks and "end" not in self.marks \
                    and now >= next_snapshot:
                self.periodic.append(_snapshot(self.pids))
                next_snapshot = now + SNAPSHOT_PERIOD
            self.reap()
            alive = [p for n, p in self.procs.items() if n not in self.exits]
            if kill_at is None:
                failed = [n for n, e in self.exits.items() if e["exit_code"] != 0]
                if failed or time.monotonic() - t_start > timeout:
                    timed_out = not failed
                    for p in alive:
                        p.send_signal(signal.SIGINT)
                    kill_at = time.monotonic() + 10.0
            elif time.monotonic() > kill_at:
                for p in alive:
                    p.kill()
        return timed_out

    def cleanup(self, watcher: StatusWatcher, sub) -> None:
        watcher.spin(0.05)
        watcher.unsubscribe(sub)
        for p in self.procs.values():
            if p.returncode is None and p.poll() is None:
                p.kill()
                p.wait()
        for f in self.files:
            f.close()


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
    common = dict(overrides)
    common["loop.mode"] = mode
    os.makedirs(log_dir, exist_ok=True)
    run = _StackRun()
    sub = watcher.subscribe(run.on_status)
    t_start = time.monotonic()
    try:
        run.start(watcher, param_files, common, mode, bag, log_dir, env)
        timed_out = run.supervise(watcher, t_start, timeout)
    finally:
        run.cleanup(watcher, sub)
    t_done = time.monotonic()
    res: Dict[str, Any] = {"mode": mode, "overrides": dict(common), "log_dir": log_dir,
                           "bag": bag, "timed_out": timed_out, "wall_total_s": t_done - t_start,
                           "exit_codes": {n: e["exit_code"] for n, e in run.exits.items()}}
    res["ok"] = not timed_out and all(e["exit_code"] == 0 for e in run.exits.values())
    states = [s for _t, s, _k in run.marks["statuses"]]
    res["status_sequence"] = states[:6] + (["..."] if len(states) > 6 else [])
    window = _end_and_window(res, run, log_dir)
    if window is not None:
        # timing is sound when the watcher heard the plant wait before it ran
        res["status_timing_ok"] = bool(states) and states[0] == "waiting"
        _add_cpu_figures(res, run, t_start, window)
    return res


def _end_and_window(res: Dict[str, Any], run: _StackRun,
                    log_dir: str) -> Optional[Tuple[Dict[str, Any], float, float, int]]:
    """The loop's window: (the CPU snapshot at its start, its start, its length s, the
    steps); ``timing`` or ``error`` go into ``res``.  None when the run cannot be
    measured."""
    marks = run.marks
    seen = [(s, k) for _t, s, k in marks["statuses"]][:8]
    if "end" not in marks:
        res["error"] = (f"the plant's end status (finished/ended) was not seen (statuses "
                        f"seen: {seen})")
        if not res["ok"]:
            res["error"] += f"; node exits {res['exit_codes']} (logs in {log_dir})"
        return None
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
        inside = [snap for snap in run.periodic if snap["wall"] >= t_running]
        if not inside:
            res.setdefault("error", f"no CPU snapshot inside the {loop_s:.3f} s loop (the "
                                    f"'running' status was not seen: {seen})")
            return None
        r = inside[0]
        res["timing"] = ("end status loop_wall_s ('running' not seen); CPU from "
                         f"{e['wall'] - r['wall']:.3f} s of the loop")
    else:
        res["error"] = (f"the plant's 'running' status was not seen and its end status has "
                        f"no loop_wall_s (statuses seen: {seen})")
        return None
    return r, t_running, loop_s, cycles


def _thread_cores(r: Dict[str, Any], e: Dict[str, Any], name: str, pid: int,
                  cpu_s: float) -> Dict[str, float]:
    """CPU cores of a node's thread groups between the snapshots r and e."""
    groups: Dict[str, float] = {}
    t0s, t1s = r["nodes"][name]["threads"], e["nodes"][name]["threads"]
    for tid, (tname, t1) in t1s.items():
        t0 = t0s.get(tid, (tname, 0.0))[1]
        g = thread_group(tname, tid, pid)
        groups[g] = groups.get(g, 0.0) + (t1 - t0)
    return {g: v / cpu_s for g, v in sorted(groups.items(), key=lambda kv: -kv[1]) if v > 0}


def _node_cpu(run: _StackRun, r: Dict[str, Any], e: Dict[str, Any], cpu_s: float,
              loop_s: float, cycles: int) -> Tuple[Dict[str, Any], float]:
    """Each node's exit figures and CPU over the snapshots r..e; and their CPU sum, s."""
    nodes: Dict[str, Any] = {}
    ours = 0.0
    for name in run.procs:
        c0, c1 = r["nodes"][name]["cpu"], e["nodes"][name]["cpu"]
        info: Dict[str, Any] = dict(run.exits.get(name, {}))
        info.pop("exit_wall", None)
        if c0 is not None and c1 is not None and cpu_s > 0:
            cpu = c1 - c0
            ours += cpu
            cores = cpu / cpu_s
            info.update(cpu_loop_s=cores * loop_s, cpu_cores=cores,
                        cpu_us_per_cycle=1e6 * cores * loop_s / max(cycles, 1))
            info["threads_cpu_cores"] = _thread_cores(r, e, name, run.pids[name], cpu_s)
        nodes[name] = info
    return nodes, ours


def _add_cpu_figures(res: Dict[str, Any], run: _StackRun, t_start: float,
                     window: Tuple[Dict[str, Any], float, float, int]) -> None:
    """Loop figures, CPU per node and the machine's load over the loop into ``res``."""
    r, t_running, loop_s, cycles = window
    e = run.marks["end"]
    end_status = run.marks["end_status"]
    cpu_s = e["wall"] - r["wall"]       # the interval of the CPU snapshots
    res.update(startup_s=t_running - t_start, loop_s=loop_s, cycles=cycles,
               plant_heard_s=run.marks.get("plant_heard", t_start) - t_start,
               samples=int(end_status.get("samples", cycles + 1)),
               cycles_per_s=cycles / loop_s if loop_s > 0 else float("nan"),
               end_status=end_status, cpu_interval_s=cpu_s,
               shutdown_s=max(x["exit_wall"] for x in run.exits.values()) - e["wall"])
    busy = (e["machine"][0] - r["machine"][0]) / CLK_TCK
    nodes, ours = _node_cpu(run, r, e, cpu_s, loop_s, cycles)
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


def _bag_report(bag: str, samples: int, run_s: float, loop_s: float) -> Dict[str, Any]:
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
