"""The stamp window (``core/stamp_window.py``, ``docs/stamp_window.md``): which stamps a
node may take, checked against the rules it states, without ROS."""

import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src",
                                "r2r_control"))

from r2r_control.core import parameters as P  # noqa: E402
from r2r_control.core.stamp_window import (AHEAD, BEHIND, OUTSIDE, RESYNC_RUN,  # noqa: E402
                                           StampWindow, command_refusal)

MS = 1_000_000   # ns: one period at 1 kHz


def _window(lockstep, window_s=1.0, n_steps=10_000):
    return StampWindow(MS, n_steps, lockstep, window_s)


@pytest.mark.parametrize("lockstep", [True, False])
def test_outside_the_run_is_refused_before_any_sample(lockstep):
    w = _window(lockstep)
    for stamp in (-MS, MS // 2, 2_000_000_000 * 10**9, 10_001 * MS, None):
        assert w.admit(stamp, 0.0)[0] == OUTSIDE, stamp
    assert w.newest_ns is None
    assert w.admit(10_000 * MS, 0.0) is None       # the last sample of the run is one


def test_lockstep_one_future_stamp_never_moves_the_window():
    w = _window(True)
    for k in range(100):
        assert w.admit(k * MS, 0.001 * k) is None
    label, why = w.admit(5000 * MS, 0.1)             # a stray, plausible stamp
    assert label == AHEAD and "ahead of the loop's clock" in why
    for k in range(100, 3000):                       # the loop goes on, also seconds later
        assert w.admit(k * MS, 0.1 + 0.01 * k) is None, k
    assert w.newest_ns == 2999 * MS and w.resyncs == 0


def test_realtime_lead_is_the_wall_time_elapsed_plus_the_window():
    w = _window(False, window_s=0.5)
    assert w.admit(1000 * MS, 10.0) is None
    assert w.check(1000 * MS + 3_500 * MS, 13.0) is None          # 3 s stall + 0.5 s lead
    assert w.check(1000 * MS + 3_501 * MS, 13.0)[0] == AHEAD
    assert w.check(1000 * MS - 500 * MS, 13.0) is None            # 0.5 s behind: in
    assert w.check(1000 * MS - 501 * MS, 13.0)[0] == BEHIND


def test_refused_stamps_never_move_the_window_and_behind_is_harmless():
    w = _window(False, window_s=0.5)
    w.admit(2000 * MS, 1.0)
    for stamp in (9000 * MS, 100 * MS, 0):
        assert w.admit(stamp, 1.001) is not None
    assert w.newest_ns == 2000 * MS
    assert w.admit(1990 * MS, 1.002) is None      # late but plausible: in, does not move it
    assert w.newest_ns == 2000 * MS


def test_resync_needs_a_quiet_window_and_two_consecutive_stamps():
    w = _window(True, window_s=1.0)
    w.admit(100 * MS, 0.0)
    # the loop moved on while this node was away (its stream is far ahead)
    assert w.admit(4000 * MS, 0.5)[0] == AHEAD     # not quiet for 1 s yet
    assert w.admit(4001 * MS, 0.6)[0] == AHEAD
    assert w.admit(6000 * MS, 1.5)[0] == AHEAD     # quiet, but does not continue 4001
    assert w.admit(6001 * MS, 1.6) is None         # continues 6000: resync
    assert w.resyncs == 1 and w.newest_ns == 6001 * MS
    assert w.admit(6002 * MS, 1.7) is None
    # one stray alone, however long the quiet, never resyncs
    w2 = _window(True)
    w2.admit(0, 0.0)
    assert w2.admit(7000 * MS, 100.0)[0] == AHEAD
    assert w2.admit(1 * MS, 100.1) is None and w2.newest_ns == MS and w2.resyncs == 0


def test_resync_on_a_run_of_consecutive_stamps_without_waiting():
    """A node behind a lockstep loop that does not wait for it (an observer while the
    controller falls back) loses samples from its queue: its stream jumps, then goes on
    one period at a time.  It takes it up after RESYNC_RUN samples, at once."""
    w = _window(True)
    w.admit(100 * MS, 0.0)
    for i in range(RESYNC_RUN - 1):
        assert w.admit((111 + i) * MS, 0.001 + 1e-5 * i)[0] == AHEAD
    assert w.admit((111 + RESYNC_RUN - 1) * MS, 0.002) is None
    assert w.resyncs == 1
    assert w.admit((111 + RESYNC_RUN) * MS, 0.0021) is None
    # the same stray five times, or strays that do not continue each other: never
    w2 = _window(True)
    w2.admit(0, 0.0)
    for i in range(3 * RESYNC_RUN):
        assert w2.admit(3000 * MS, 0.001 * i)[0] == AHEAD
        assert w2.admit((5000 + 7 * i) * MS, 0.001 * i)[0] == AHEAD
    assert w2.resyncs == 0 and w2.newest_ns == 0


def test_a_stray_taken_first_is_given_back_to_the_loop():
    """The first stamp a node sees is checked against the grid and the end only: a stray
    near the end taken first makes the loop's samples look "behind", and the loop's own
    stream takes the window back after RESYNC_RUN of them (lockstep: the waiting plant's
    re-sends of one sample, after a quiet window)."""
    w = _window(False)
    assert w.admit(9000 * MS, 0.0) is None                 # the stray, first
    for k in range(RESYNC_RUN - 1):
        assert w.admit(k * MS, 0.01 + 0.001 * k)[0] == BEHIND
    assert w.admit((RESYNC_RUN - 1) * MS, 0.02) is None
    assert w.newest_ns == (RESYNC_RUN - 1) * MS and w.resyncs == 1
    lock = _window(True)
    assert lock.admit(9000 * MS, 0.0) is None
    assert lock.admit(0, 0.1)[0] == BEHIND                  # the plant's sample 0 ...
    assert lock.admit(0, 1.1) is None                       # ... re-sent after 1 s
    assert lock.newest_ns == 0 and lock.admit(MS, 1.2) is None


def test_command_stamps_answer_a_sample_the_plant_has_sent():
    clock, last = 5000 * MS, 10_000 * MS
    assert command_refusal(clock, clock, MS, last, 1.0) is None
    assert command_refusal(clock - 1000 * MS, clock, MS, last, 1.0) is None
    assert command_refusal(clock + MS, clock, MS, last, 1.0)[0] == AHEAD
    assert command_refusal(clock - 1001 * MS, clock, MS, last, 1.0)[0] == BEHIND
    assert command_refusal(0, clock, MS, last, 1.0)[0] == BEHIND     # a t = 0 zero torque
    assert command_refusal(clock + 1, clock, MS, last, 1.0)[0] == OUTSIDE


def test_from_flat_reads_the_loop_parameters():
    flat = {**P.defaults(), "loop.rate_hz": 300.0, "loop.duration": 2.0,
            "loop.mode": "realtime", "loop.stamp_window": 0.25}
    w = StampWindow.from_flat(flat)
    assert w.period_ns == 3_333_333 and w.last_ns_allowed == 600 * 3_333_333
    assert not w.lockstep and w.window_ns == 250_000_000


@pytest.mark.parametrize("bad", [0.0, -1.0])
def test_bad_window_is_refused(bad):
    with pytest.raises(ValueError):
        StampWindow(MS, 10, True, bad)
    with pytest.raises(P.ParameterError):
        P.validate({**P.defaults(), "loop.stamp_window": bad})
