"""Every node exits within a bound, with its status (``run_node``'s exit deadline).

Real processes (``test/helpers/hanging_node.py``, ``test/helpers/dummy_node.py``):

* a node whose teardown hangs (``destroy_node`` sleeps 60 s) exits within
  ``loop.teardown_timeout`` of saying it shuts down, with the status it asked for;
* a node stuck in a callback (it never returns to its spin loop, so a signal is never
  handed to it in order) still exits after SIGTERM, within the hard deadline (8 s),
  with status 1 (not an orderly stop);
* a healthy node stops in order on SIGINT and on SIGTERM: exit 0 within a second or
  two, the log says so, and there is no FATAL line and no traceback;
* so does a node whose 1 kHz timer is always due (every tick takes 1.5 ms: the
  EventsExecutor's spin timeout then never ends a slice; seen as an 8 s hard-deadline
  exit of a plant on a loaded CI machine).
"""

import os
import signal
import subprocess
import sys
import time

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
HANGING = os.path.join(HERE, "helpers", "hanging_node.py")
DUMMY = os.path.join(HERE, "helpers", "dummy_node.py")


def _start(script, args, env):
    return subprocess.Popen([sys.executable, script, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, env=env, text=True)


def _wait_for_line(proc, text, timeout=60.0):
    """Lines of ``proc``'s output up to the first that holds ``text``."""
    seen = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        seen.append(line)
        if text in line:
            return seen
    proc.kill()
    pytest.fail(f"no {text!r} in the output:\n{''.join(seen)}")


def _finish(proc, timeout):
    """(exit status, seconds it took, rest of the output)."""
    t0 = time.monotonic()
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        pytest.fail(f"still running after {timeout} s:\n{out}")
    return proc.returncode, time.monotonic() - t0, out


def test_teardown_that_hangs_is_cut_at_the_deadline(ros_env):
    proc = _start(HANGING, ["--exit-after", "20", "--status", "4", "--hang-teardown", "60",
                            "--ros-args", "-p", "loop.teardown_timeout:=1.0"], ros_env)
    _wait_for_line(proc, "HANGING IN TEARDOWN")
    rc, took, out = _finish(proc, 30.0)
    print(f"teardown hung: exit {rc} {took:.2f} s after it began\n{out}")
    assert rc == 4, out
    assert took < 1.0 + 2.0, took            # the deadline, plus a loaded machine's delay
    assert "teardown took longer than loop.teardown_timeout" in out, out


@pytest.mark.parametrize("where", ["teardown", "exit"])
def test_native_hang_holding_the_gil_ends_with_the_nodes_status(ros_env, where):
    """A hang in native code that holds the GIL (libc sleep through ctypes.PyDLL), in the
    teardown or in the interpreter's exit after run_node returned (seen in CI: a
    controller ended -14 by SIGALRM in its teardown, a recorder -15 by the launcher's
    SIGTERM in its exit): the process ends with the node's own status, 4, within the
    bound (teardown: loop.teardown_timeout 1 s + 2 s; exit: 3 s + 2 s), and a hung
    teardown leaves every thread's stack in its output."""
    hang = ["--hang-teardown", "60"] if where == "teardown" else ["--hang-exit", "60"]
    proc = _start(HANGING, ["--exit-after", "20", "--status", "4", *hang, "--native",
                            "--ros-args", "-p", "loop.teardown_timeout:=1.0"], ros_env)
    _wait_for_line(proc, "HANGING IN TEARDOWN" if where == "teardown"
                   else "HANGING IN THE EXIT")
    rc, took, out = _finish(proc, 30.0)
    print(f"native hang in the {where}: exit {rc} {took:.2f} s after it began\n{out}")
    assert rc == 4, out
    bound = 1.0 + 2.0 if where == "teardown" else 3.0 + 2.0
    assert took < bound + 2.0, took
    if where == "teardown":
        assert "most recent call first" in out, out


def test_stuck_callback_still_exits_on_sigterm(ros_env):
    proc = _start(HANGING, ["--hang-callback", "120"], ros_env)
    _wait_for_line(proc, "HANGING IN A CALLBACK")
    proc.send_signal(signal.SIGTERM)
    rc, took, out = _finish(proc, 30.0)
    print(f"stuck callback, SIGTERM: exit {rc} after {took:.2f} s\n{out}")
    assert rc == 1, out                       # not an orderly stop: not 0
    assert 7.0 < took < 8.0 + 3.0, took      # the hard deadline of 8 s
    assert "no orderly exit" in out, out


@pytest.mark.parametrize("extra", [[], ["--overdue-tick", "0.0015"],
                                   ["--overdue-tick", "0.0015", "--executor", "single"]],
                         ids=["idle", "overdue-timer", "overdue-timer-single"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_healthy_node_stops_in_order(ros_env, sig, extra):
    proc = _start(DUMMY, extra, ros_env)
    _wait_for_line(proc, "READY")
    time.sleep(0.3)
    proc.send_signal(sig)
    rc, took, out = _finish(proc, 30.0)
    print(f"{sig.name}: exit {rc} after {took:.2f} s\n{out}")
    assert rc == 0, out
    assert took < 3.0, took
    assert f"{sig.name}: stopping in order" in out, out
    assert "FATAL" not in out and "Traceback" not in out, out
