"""The bookkeeping of completeness, without DDS: Coverage (which samples a bag holds),
HistoryPublisher.repair (what a producer can re-send) and ExitDeadline (the watchdog)."""

import os
import subprocess
import sys
import textwrap

import pytest

from r2r_control.ros.recorder_coverage import Coverage, count, ranges

PERIOD = 1_000_000


def test_ranges_and_count():
    assert ranges([0, 1, 2, 5, 7, 8]) == [[0, 2], [5, 5], [7, 8]]
    assert ranges([]) == []
    assert count([[0, 2], [5, 5], [7, 8]]) == 6


def test_coverage_missing_absent_and_off_grid():
    c = Coverage(PERIOD, 1000)
    assert c.index(3 * PERIOD) == 3
    assert c.index(3 * PERIOD + 1) is None          # not on the grid
    assert c.index(-PERIOD) is None and c.index(1000 * PERIOD) is None   # outside the run
    for k in range(100):
        if k not in (10, 11, 50):
            assert c.add(k)
    assert not c.add(20)                             # a re-send
    assert c.has(20) and not c.has(10) and not c.has(500)
    assert c.missing(100) == [[10, 11], [50, 50]]
    assert c.missing_in(9, 12) and not c.missing_in(12, 49)
    c.mark_absent([[50, 50]])                        # the producer never sent it
    assert c.missing(100) == [[10, 11]] and c.count_absent(100) == 1
    c.add(10), c.add(11)
    assert c.missing(100) == [] and c.count_missing(100) == 0
    assert c.missing(120) == [[100, 119]]            # what came after is missing too
    assert c.highest == 99


def test_coverage_grows_to_capacity_only():
    c = Coverage(PERIOD, 10_000_000)
    assert c.add(9_999_999)
    assert c.count_missing(10_000_000) == 9_999_999
    with pytest.raises(IndexError):
        c.add(10_000_000 + 5)


class _FakePub:
    def __init__(self):
        self.sent = []

    def publish(self, raw):
        self.sent.append(raw)


class _FakeNode:
    def create_publisher(self, *_args):
        return _FakePub()


def _raw(k):
    import struct
    return b"\x00\x01\x00\x00" + struct.pack("<iI", *divmod(k * PERIOD, 1_000_000_000)) + b"x"


def test_history_publisher_repair_tells_never_sent_from_evicted():
    from r2r_control.ros.node_runtime import HistoryPublisher

    pub = HistoryPublisher(_FakeNode(), None, "/r2r/command", None, depth=5)
    for k in (0, 1, 2, 3, 5, 6, 7):                  # 4 never sent; 0, 1 fall out (depth 5)
        pub.publish(_raw(k))
    pub.publish(_raw(7))                             # a re-send keeps one entry
    sent, never, evicted = pub.repair([[0, 8]], PERIOD)
    assert sent == 5                                  # 2, 3, 5, 6, 7
    assert evicted == [[0, 1]]                        # sent once, older than the history
    assert never == [[4, 4], [8, 8]]                  # never published
    assert pub._repair_pub.sent == [_raw(k) for k in (2, 3, 5, 6, 7)]


@pytest.mark.parametrize("replace, expect", [(False, 1.0), (True, 3.0)])
def test_exit_deadline_ends_the_process_with_its_status(replace, expect):
    code = textwrap.dedent(f"""
        import time
        from r2r_control.ros.node_runtime import exit_deadline
        t0 = time.monotonic()
        exit_deadline().arm(1.0, 7, "first")
        exit_deadline().arm(3.0, 9 if {replace} else 7, "second", replace={replace})
        time.sleep(30)
    """)
    import time
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, env=dict(os.environ))
    took = time.monotonic() - t0
    assert proc.returncode == (9 if replace else 7), proc.stderr
    assert expect - 0.2 < took < expect + 5.0, took   # (+ interpreter start-up)
    assert ("second" if replace else "first") in proc.stderr
