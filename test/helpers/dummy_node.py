"""Tiny node for the run_node subprocess tests (not a test module).

    python test/helpers/dummy_node.py [--executor events|single] [--ros-args ...]

Declares the controller table, prints READY on stdout once spinning, publishes a
JointState at 100 Hz on ``dummy_out`` and echoes ``dummy_in``.  ``--exit-after N``
calls ``request_shutdown(status)`` after N timer ticks (``--status S``, default 0).
``--crash`` raises RuntimeError in the first timer tick.  ``--busy S`` makes the
first tick a pure-Python loop of S seconds between the lines BUSY and BUSY DONE (a
callback a signal must not cut short).  ``--overdue-tick S`` adds a 1 kHz timer whose
every tick takes S seconds (S > 1 ms: the timer is always due, as the plant's tick on a
loaded machine).
"""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..",
                                "src", "r2r_control"))

from sensor_msgs.msg import JointState  # noqa: E402

from r2r_control.core.parameters import node_table  # noqa: E402
from r2r_control.ros.node_runtime import (QOS_CONTROL, StackNode, labeled_vector,  # noqa: E402
                                          run_node)
from r2r_control.ros.param_table import ParameterGuard, declare_table  # noqa: E402


class DummyNode(StackNode):
    def __init__(self, exit_after=0, status=0, crash=False, busy=0.0, overdue_tick=0.0):
        super().__init__("controller")
        self.params = declare_table(self, node_table("controller"))  # before publishers
        self.guard = ParameterGuard(self, node_table("controller"), lambda c: None)
        self.pub = self.create_publisher(JointState, "dummy_out", QOS_CONTROL)
        self.sub = self.create_subscription(JointState, "dummy_in", self._echo, QOS_CONTROL)
        self.ticks = 0
        self.exit_after, self.status, self.crash, self.busy = exit_after, status, crash, busy
        self.timer = self.create_timer(0.01, self._tick)
        self.overdue_tick = overdue_tick
        if overdue_tick:
            self.fast_timer = self.create_timer(0.001, self._overdue_tick)

    def _overdue_tick(self):
        end = time.perf_counter() + self.overdue_tick
        while time.perf_counter() < end:
            pass

    def _echo(self, msg):
        self.pub.publish(msg)

    def _tick(self):
        if self.ticks == 0:
            print("READY", flush=True)
            if self.crash:
                raise RuntimeError("dummy crash")
            if self.busy:
                print("BUSY", flush=True)
                end, n = time.monotonic() + self.busy, 0
                while time.monotonic() < end:
                    n += 1
                print(f"BUSY DONE {n}", flush=True)
        self.ticks += 1
        self.pub.publish(labeled_vector(self.get_clock().now().nanoseconds, ["k_T2"],
                                        [self.params["controller.k_T2"]]))
        if self.exit_after and self.ticks >= self.exit_after:
            self.request_shutdown(self.status, f"{self.ticks} ticks done")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    ros_args = []
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        argv, ros_args = argv[:i], argv[i:]
    ap = argparse.ArgumentParser()
    ap.add_argument("--executor", default="events")
    ap.add_argument("--exit-after", type=int, default=0)
    ap.add_argument("--status", type=int, default=0)
    ap.add_argument("--crash", action="store_true")
    ap.add_argument("--busy", type=float, default=0.0)
    ap.add_argument("--overdue-tick", type=float, default=0.0)
    opts = ap.parse_args(argv)
    return run_node(DummyNode, [sys.argv[0]] + ros_args, executor=opts.executor,
                    node_kwargs=dict(exit_after=opts.exit_after, status=opts.status,
                                     crash=opts.crash, busy=opts.busy,
                                     overdue_tick=opts.overdue_tick))


if __name__ == "__main__":
    sys.exit(main())
