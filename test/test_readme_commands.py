"""The README's "In a normal ROS 2 Jazzy workspace" commands work as printed.

The ``ros2 run r2r_control <exe> <args...>`` lines of that block are run exactly as
printed, each as its own process and in the printed order (the plant first), with a
short pause between them; only ``ros2 run r2r_control <exe>`` is replaced by the
installed console script (``install/r2r_control/lib/r2r_control/<exe>``, where ``ros2
run`` finds it) or, without a build, ``python -m r2r_control.ros.<exe>_node``.  The
working directory is a temporary copy of what the lines need (``config/``, an empty
``bags/``).  The other lines of the block (``source ...``, ``rosdep``, ``colcon``) are
not run.  The run must end by itself: every process exits 0, and the bag has every
sample on every signal topic and the plant's final status ``finished``.
"""

import json
import re
import shlex
import shutil
import sys
import time

import pytest

from helpers import stack_common as S

from r2r_control.dataio import bagio, topics

README = S.REPO_ROOT / "README.md"
HEADING = "### In a normal ROS 2 Jazzy workspace"
PREFIX = ["ros2", "run", "r2r_control"]
INSTALLED = S.REPO_ROOT / "install" / "r2r_control" / "lib" / "r2r_control"
PAUSE = 0.5          # s between two starts


def readme_block() -> list:
    """The lines of the first fenced code block after HEADING."""
    text = README.read_text()
    assert HEADING in text, f"README.md has no heading {HEADING!r}"
    after = text.split(HEADING, 1)[1]
    m = re.search(r"```[a-z]*\n(.*?)```", after, re.S)
    assert m, f"no code block after {HEADING!r}"
    return m.group(1).splitlines()


def ros2_run_lines() -> list:
    """``[(exe, [args...])]`` of the block's ``ros2 run r2r_control`` lines, in order."""
    out = []
    for line in readme_block():
        words = shlex.split(line, comments=True)
        if words[:3] == PREFIX:
            out.append((words[3], words[4:]))
    return out


def executable(exe: str) -> list:
    script = INSTALLED / exe
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-m", f"r2r_control.ros.{exe}_node"]


def _arg_values(args, flag):
    return [args[i + 1] for i, a in enumerate(args) if a == flag]


def test_block_is_the_four_nodes_plant_first():
    lines = ros2_run_lines()
    assert [exe for exe, _ in lines] == ["plant", "observer", "controller", "recorder"], lines
    text = " ".join(" ".join(a) for _, a in lines)
    # no subscriber count the user has to get right
    assert "wait_for_subscribers" not in text and "wait_for_recorder" not in text
    # every node gets the same parameter files (the observer overlay sets the controller's
    # switching too)
    files = {tuple(_arg_values(a, "--params-file")) for _, a in lines}
    assert len(files) == 1, files
    assert "set it to 3" not in README.read_text()


def test_readme_commands_record_a_complete_run(ros_env, tmp_path):
    lines = ros2_run_lines()
    work = tmp_path / "ws"
    work.mkdir()
    files = sorted({f for _, a in lines for f in _arg_values(a, "--params-file")})
    for f in files:                       # what the lines name, copied as it is in the repo
        dest = work / f
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(S.REPO_ROOT / f, dest)
    (work / "bags").mkdir()
    bag_arg = [p for _, a in lines for p in _arg_values(a, "-p")
               if p.startswith("recorder.bag_path:=")]
    assert len(bag_arg) == 1, bag_arg
    bag = work / bag_arg[0].split(":=", 1)[1]
    assert not bag.exists()
    logs = tmp_path / "logs"
    logs.mkdir()
    procs = {}
    try:
        for i, (exe, args) in enumerate(lines):
            if i:
                time.sleep(PAUSE)
            cmd = executable(exe) + args
            print(f"[readme] {' '.join(cmd)}")
            procs[exe] = S.popen(cmd, ros_env, logs / f"{exe}.log", cwd=str(work))
        codes = S.wait_all(procs, 300.0)
    finally:
        S.kill_all(procs)
    text = S.logs_text(logs, procs)
    assert codes == {exe: 0 for exe, _ in lines}, (codes, text)
    params = S.merged_params([str(work / f) for f in _arg_values(lines[0][1], "--params-file")])
    n = int(round(params["loop.duration"] * params["loop.rate_hz"])) + 1
    summary = bagio.bag_summary(bag)
    counts = {t: summary["topics"].get(t, {}).get("count", 0) for t in S.SIGNAL_TOPICS}
    print(f"[readme] bag {bag}: {counts} of {n} samples")
    assert counts == {t: n for t in S.SIGNAL_TOPICS}, (counts, n, text)
    last = json.loads(bagio.read_strings(bag, topics.STATUS)[-1][1])
    assert last["state"] == "finished" and last["samples"] == n, last


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
