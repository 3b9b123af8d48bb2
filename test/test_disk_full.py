"""A full disk under the recorder (issue 11): a clear end, exit 3, and a bag that
``recover_bag`` reads back up to the last flush.

The bag goes to a 3 MiB tmpfs (mounted by the test: needs root or CAP_SYS_ADMIN, skipped
otherwise), the paper scenario with HGDOB in lockstep for 8 s, ``recorder.flush_interval``
0.2 s, through the launcher as a user would start it.  Checked: the recorder says
"No space left on device" and exits 3, with no traceback; the launcher reports the run
FAILED (exit 1) with the recorder's exit; ``recover_bag`` in place refuses with a
``BagError`` that says what to do (there is no room to write the recovered bag); on a
copy it recovers a gap-free run from sample 0 that holds every measurement the recorder
had written but those of the pending chunk (at most 1 MiB; with the 0.2 s flush about
170 of 2741 samples here), and its values equal ``simulate()``.
"""

import shutil
import subprocess
import sys

import numpy as np
import pytest

from helpers import stack_common as S

from r2r_control.dataio import bagio, topics
from r2r_control.core.simulation import simulate

FLUSH = 0.2     # s, recorder.flush_interval
RATE = 1000.0


@pytest.fixture
def small_fs(tmp_path):
    mnt = tmp_path / "small"
    mnt.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mnt)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a 3 MiB tmpfs here ({proc.stderr.strip() or 'not root'}): "
                    "the full-disk case needs root or CAP_SYS_ADMIN")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_full_disk_ends_the_run_clearly_and_the_bag_recovers(small_fs, tmp_path, ros_env):
    bag = small_fs / "run"
    files = S.param_files("hgdob")
    cmd = [sys.executable, "-m", "r2r_control.launcher", *[a for f in files for a in
                                                          ("--params-file", f)],
           "--bag", str(bag), "-p", "loop.duration:=8.0",
           "-p", f"recorder.flush_interval:={FLUSH}"]
    proc = subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=600,
                          cwd=str(tmp_path))
    out = proc.stdout + proc.stderr
    print(out[-3000:])
    assert proc.returncode == 1, out
    assert "run FAILED" in out and "recorder 3" in out, out
    assert "No space left on device" in out, out
    assert "Traceback" not in out, out
    logs = S.logs_text(tmp_path / "log" / "runs" / "run", ["recorder"])
    assert "Traceback" not in logs, logs
    written = int(next(line for line in logs.splitlines() if "bag closed" in line)
                  .split("/r2r/measurement ")[1].split(",")[0])

    with pytest.raises(bagio.BagError, match="copy the bag folder to a filesystem with room"):
        bagio.recover_bag(bag)

    copy = tmp_path / "copy"
    shutil.copytree(bag, copy)
    report = bagio.recover_bag(copy)
    m = bagio.read_bag(copy, [topics.MEASUREMENT])[topics.MEASUREMENT]
    print(f"written {written}, recovered {len(m)} measurements; {report['chunks_ok']} chunks, "
          f"{report['torn_bytes']} torn bytes")
    assert report["recovered"] and m.stamp_ns[0] == 0
    assert np.all(np.diff(m.stamp_ns) == int(1e9 / RATE))
    # what is lost is the pending chunk: at most FLUSH s of data when the recorder keeps
    # up (printed), and never more than the 1 MiB at which a chunk closes anyway (the
    # bound that holds however loaded the machine is)
    size = sum(f.stat().st_size for f in bag.iterdir() if f.suffix == ".mcap")
    one_chunk = 2**20 / (size / written)
    assert len(m) >= written - one_chunk, (len(m), written, one_chunk)
    sim = simulate(S.merged_params(files, **{"loop.duration": 8.0}))
    n = len(m)
    np.testing.assert_array_equal(m.effort[:, 2], sim.measurement["tension"][:n])
