"""A node that hangs where it is told to, for the exit-deadline tests (not a test module).

    python test/helpers/hanging_node.py --hang-teardown S [--exit-after N --status K]
    python test/helpers/hanging_node.py --hang-callback S
    python test/helpers/hanging_node.py --exit-after N --status K --hang-exit S [--native]
    [--ros-args -p loop.teardown_timeout:=T ...]

Declares the loop table (``loop.teardown_timeout`` among it) and prints READY on stdout
once spinning.  ``--exit-after N`` requests shutdown with ``--status`` after N timer
ticks; ``--hang-teardown S`` then sleeps S s in ``destroy_node`` (a teardown that never
returns); ``--hang-callback S`` sleeps S s inside the first timer callback (a node that
never comes back to its spin loop, so no signal is ever delivered to it in order);
``--hang-exit S`` sleeps S s in an ``atexit`` handler, i.e. in the interpreter's exit
after ``run_node`` returned.  ``--native``: those sleeps are libc ``sleep`` called through
``ctypes.PyDLL``, which keeps the GIL (a hang in native code, as in rclpy or Fast DDS).
"""

import argparse
import atexit
import ctypes
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..",
                                "src", "r2r_control"))

from r2r_control.core.parameters import GROUPS  # noqa: E402
from r2r_control.ros.node_runtime import StackNode, run_node  # noqa: E402
from r2r_control.ros.param_table import declare_table  # noqa: E402


def _sleep(seconds, native):
    if native:
        ctypes.PyDLL(None).sleep(int(seconds))   # holds the GIL: no Python thread runs
    else:
        time.sleep(seconds)


class HangingNode(StackNode):
    def __init__(self, exit_after=0, status=0, hang_teardown=0.0, hang_callback=0.0,
                 native=False):
        super().__init__("hanging")
        self.params = declare_table(self, GROUPS["loop"])
        self.ticks = 0
        self.exit_after, self.status = exit_after, status
        self.hang_teardown, self.hang_callback = hang_teardown, hang_callback
        self.native = native
        self.timer = self.create_timer(0.01, self._tick)

    def _tick(self):
        if self.ticks == 0:
            print("READY", flush=True)
            if self.hang_callback:
                print("HANGING IN A CALLBACK", flush=True)
                time.sleep(self.hang_callback)
        self.ticks += 1
        if self.exit_after and self.ticks >= self.exit_after:
            self.request_shutdown(self.status, f"{self.ticks} ticks done")

    def destroy_node(self):
        if self.hang_teardown:
            print("HANGING IN TEARDOWN", flush=True)
            _sleep(self.hang_teardown, self.native)
        super().destroy_node()


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    ros_args = []
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        argv, ros_args = argv[:i], argv[i:]
    ap = argparse.ArgumentParser()
    ap.add_argument("--exit-after", type=int, default=0)
    ap.add_argument("--status", type=int, default=0)
    ap.add_argument("--hang-teardown", type=float, default=0.0)
    ap.add_argument("--hang-callback", type=float, default=0.0)
    ap.add_argument("--hang-exit", type=float, default=0.0)
    ap.add_argument("--native", action="store_true")
    o = ap.parse_args(argv)
    if o.hang_exit:
        def hang_at_exit():
            print("HANGING IN THE EXIT", flush=True)
            _sleep(o.hang_exit, o.native)
        atexit.register(hang_at_exit)
    return run_node(HangingNode, [sys.argv[0]] + ros_args,
                    node_kwargs=dict(exit_after=o.exit_after, status=o.status,
                                     hang_teardown=o.hang_teardown,
                                     hang_callback=o.hang_callback, native=o.native))


if __name__ == "__main__":
    sys.exit(main())
