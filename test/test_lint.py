"""The code passes flake8 (issue 12): pinned in requirements.txt, configured in .flake8
(line length 100, the rules it leaves out and why), over src/, launch_scripts/ and test/.

A second test runs the same configuration on a file with an unused import and an
undefined name, so that a flake8 that checks nothing (a wrong path, an empty config)
fails here instead of passing."""

import os
import pathlib
import subprocess
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parent.parent


def _flake8(*paths, cwd=REPO):
    try:
        import flake8  # noqa: F401
    except ImportError:
        if os.environ.get("R2R_FULL_ENV"):
            raise
        pytest.skip("flake8 is not installed (bash launch_scripts/setup_env.sh installs it)")
    return subprocess.run([sys.executable, "-m", "flake8", "--config", str(REPO / ".flake8"),
                           *map(str, paths)], cwd=cwd, capture_output=True, text=True)


def test_code_passes_flake8():
    proc = _flake8("src", "launch_scripts", "test")
    assert proc.returncode == 0 and not proc.stdout, proc.stdout[-4000:] + proc.stderr


def test_flake8_finds_what_it_should(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import os\n\n\ndef f():\n    return undefined_name\n")
    proc = _flake8(bad)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "F401 'os' imported but unused" in proc.stdout, proc.stdout
    assert "F821 undefined name 'undefined_name'" in proc.stdout, proc.stdout


def test_broad_excepts_say_what_they_guard():
    """Issue 12: no ``except Exception`` / ``except BaseException`` / bare ``except:`` in
    the package without a comment on its line naming what it guards."""
    broad = ("except Exception", "except BaseException", "except:")
    found = []
    for path in sorted((REPO / "src" / "r2r_control" / "r2r_control").rglob("*.py")):
        for n, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split("#", 1)[0]
            if any(code.strip().startswith(b) for b in broad) and "#" not in line:
                found.append(f"{path.relative_to(REPO)}:{n}: {line.strip()}")
    assert not found, "\n".join(found)
