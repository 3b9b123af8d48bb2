"""Start the node stack as separate processes, record the run, wait for its end.

Works without ros2cli/launch (it starts ``python -m r2r_control.ros.<node>_node``
processes directly), and equally inside a Jazzy install.  Usage::

    python -m r2r_control.launcher --params-file config/paper_scenario.yaml \\
        --params-file config/paper_hgdob.yaml --bag bags/hgdob_run

Exit status: 0 when every node exited 0, else 1 (naming the node(s) that failed);
2 for bad arguments.  SIGINT/SIGTERM to the launcher are passed on to the nodes as
SIGINT, so the recorder closes its bag.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Dict, Iterable, List, Mapping, Optional, Sequence

from .core import parameters as P

NODES = ("plant", "observer", "controller", "recorder")


@dataclass
class StackResult:
    """Outcome of one node-stack run."""

    bag_path: Optional[str]
    returncodes: Dict[str, Optional[int]]
    wall_time: float
    log_dir: str
    timed_out: bool = False
    failed: List[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failed and not self.timed_out


def node_command(node: str, param_files: Sequence[str], overrides: Dict[str, str],
                 python: str = sys.executable) -> List[str]:
    """Command line that starts one node with its parameter files and overrides."""
    cmd = [python, "-m", f"r2r_control.ros.{node}_node", "--ros-args", "-r", f"__node:={node}"]
    for f in param_files:
        cmd += ["--params-file", os.path.abspath(f)]
    for name, value in overrides.items():
        cmd += ["-p", f"{name}:={value}"]
    return cmd


def node_overrides(node: str, bag_path: Optional[str], common: Mapping[str, str],
                   mode: str = "lockstep", record: bool = True) -> Dict[str, str]:
    """The ``-p`` overrides :func:`run_stack` gives ``node``: ``common`` plus sim time
    (lockstep, all but the plant), the plant's subscriber count and the bag path."""
    out = dict(common)
    if mode == "lockstep" and node != "plant":
        out["use_sim_time"] = "true"
    if node == "plant":
        out["plant.wait_for_subscribers"] = str(3 if record else 2)
    if node == "recorder":
        out["recorder.bag_path"] = os.path.abspath(bag_path)
    return out


def signal_and_wait(procs: Iterable[subprocess.Popen], sig: int,
                    wait: float) -> List[subprocess.Popen]:
    """Send ``sig`` to every process still running, wait up to ``wait`` s in total for
    them to exit, and return those still running."""
    procs = list(procs)
    for proc in procs:
        if proc.poll() is None:
            try:
                proc.send_signal(sig)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + wait
    for proc in procs:
        remaining = deadline - time.monotonic()
        if proc.poll() is None and remaining > 0:
            try:
                proc.wait(remaining)
            except subprocess.TimeoutExpired:
                pass
    return [proc for proc in procs if proc.poll() is None]


def run_stack(param_files: Sequence[str], bag_path: Optional[str] = None, *,
              overrides: Optional[Dict[str, str]] = None, mode: Optional[str] = None,
              timeout: Optional[float] = None, log_dir: Optional[str] = None,
              env: Optional[Dict[str, str]] = None, record: bool = True,
              log=print) -> StackResult:
    """Run the node stack once and return how each node exited.

    Parameters
    ----------
    param_files : sequence of str
        ROS 2 parameter files given to every node (later ones override).
    bag_path : str, optional
        Where the recorder writes the bag (must not exist); default bags/run_<time>.
    overrides : dict, optional
        ``name -> value`` text given to every node as ``-p name:=value``.
    mode : {"lockstep", "realtime"}, optional
        Overrides ``loop.mode``.
    timeout : float, optional
        Wall-clock limit, s (default: 20 x the run duration + 60 s); the nodes are then
        stopped with SIGINT and the result is marked timed out.
    """
    flat = P.load_parameter_files(list(param_files)) if param_files else P.validate(P.defaults())
    common: Dict[str, str] = dict(overrides or {})
    if mode:
        common["loop.mode"] = mode
    mode = common.get("loop.mode", flat["loop.mode"])
    duration = float(common.get("loop.duration", flat["loop.duration"]))
    if timeout is None:
        timeout = 20.0 * duration + 60.0
    nodes = list(NODES if record else NODES[:-1])
    if record:
        if bag_path is None:
            from .ros.recorder_node import default_bag_path  # noqa: WPS433 (rclpy import)
            bag_path = default_bag_path()
        if os.path.exists(bag_path):
            raise FileExistsError(f"bag {bag_path} exists already; choose another path")
    log_dir = log_dir or os.path.join("log", "runs",
                                      os.path.basename(bag_path or f"run_{os.getpid()}"))
    os.makedirs(log_dir, exist_ok=True)

    procs: Dict[str, subprocess.Popen] = {}
    files = []
    t0 = time.monotonic()
    timed_out = False
    interrupted = []

    def on_signal(signum, _frame):
        interrupted.append(signum)

    old_handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for node in nodes:
            out = open(os.path.join(log_dir, f"{node}.log"), "wb")
            files.append(out)
            # own process group: a Ctrl-C in the terminal reaches only the launcher, which
            # passes exactly one SIGINT on to each node
            cmd = node_command(node, param_files,
                               node_overrides(node, bag_path, common, mode, record))
            procs[node] = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT,
                                           env=env if env is not None else os.environ.copy(),
                                           process_group=0)
        log(f"started {', '.join(f'{n} (pid {p.pid})' for n, p in procs.items())}; "
            f"logs in {log_dir}")
        while any(p.poll() is None for p in procs.values()):
            if interrupted:
                log("interrupted: stopping the nodes (SIGINT)")
                signal_and_wait(procs.values(), signal.SIGINT, 10.0)
                break
            if time.monotonic() - t0 > timeout:
                timed_out = True
                log(f"timeout after {timeout:g} s: stopping the nodes")
                signal_and_wait(procs.values(), signal.SIGINT, 10.0)
                break
            failed_early = [n for n, p in procs.items() if p.poll() not in (None, 0)]
            if failed_early:
                log(f"node(s) failed: {', '.join(failed_early)}; stopping the others")
                signal_and_wait(procs.values(), signal.SIGINT, 10.0)
                break
            time.sleep(0.05)
        signal_and_wait(procs.values(), signal.SIGTERM, 5.0)
        signal_and_wait(procs.values(), signal.SIGKILL, 5.0)
    finally:
        for s, h in old_handlers.items():
            signal.signal(s, h)
        for f in files:
            f.close()
    codes = {n: p.returncode for n, p in procs.items()}
    failed = [n for n, c in codes.items() if c != 0]
    result = StackResult(bag_path if record else None, codes, time.monotonic() - t0, log_dir,
                         timed_out, failed)
    if failed:
        for n in failed:
            tail = open(os.path.join(log_dir, f"{n}.log"), "rb").read()[-2000:]
            log(f"--- {n} exited {codes[n]}; last lines of its log:\n"
                + tail.decode("utf-8", "replace"))
    return result


def _parse_overrides(items: Sequence[str]) -> Dict[str, str]:
    out = {}
    for item in items:
        if ":=" not in item:
            raise ValueError(f"override {item!r} is not of the form name:=value")
        name, value = item.split(":=", 1)
        out[name] = value
    return out


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="run_stack", description=__doc__.split("\n")[0])
    parser.add_argument("--params-file", action="append", default=[],
                        help="ROS 2 parameter file for every node (repeatable)")
    parser.add_argument("--bag", default=None, help="bag folder to write (must not exist)")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default=None)
    parser.add_argument("-p", "--param", action="append", default=[], metavar="NAME:=VALUE",
                        help="parameter override for every node (repeatable)")
    parser.add_argument("--timeout", type=float, default=None, help="wall-clock limit, s")
    parser.add_argument("--no-record", action="store_true", help="do not start the recorder")
    args = parser.parse_args(argv)
    try:
        overrides = _parse_overrides(args.param)
        result = run_stack(args.params_file, args.bag, overrides=overrides, mode=args.mode,
                           timeout=args.timeout, record=not args.no_record)
    except (ValueError, FileExistsError, P.ParameterError) as exc:
        print(f"run_stack: {exc}", file=sys.stderr)
        return 2
    codes = ", ".join(f"{n} {c}" for n, c in result.returncodes.items())
    print(f"run {'OK' if result.ok else 'FAILED'} in {result.wall_time:.1f} s (exit codes: "
          f"{codes})" + (f"; bag: {result.bag_path}" if result.bag_path else ""))
    return 0 if result.ok else 1


if __name__ == "__main__":
    sys.exit(main())
