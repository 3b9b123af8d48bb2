"""DDS Security (SROS2) with the pinned wheels (issue 11; README, "Untrusted input").

The Fast DDS of ``ros-rmw-fastrtps-cpp`` / ``libfastrtps.so.2.14`` in the pinned Jazzy
wheels is built without the security plugins.  What matters is that asking for security
is never silently ignored: with ``ROS_SECURITY_ENABLE=true`` and
``ROS_SECURITY_STRATEGY=Enforce`` a node of the stack refuses to start, with one line
naming the reason and exit 2, and it never joins the graph insecurely.  Should the wheels
gain the plugins, the first test fails and says so, and the README must then tell how to
run the stack with enclaves.
"""

import subprocess
import sys

import pytest


def _keystore(root):
    """A keystore layout rcl accepts (files of the right names; their contents do not
    matter before the middleware looks at them)."""
    enclave = root / "enclaves" / "r2r"
    enclave.mkdir(parents=True)
    for name in ("identity_ca.cert.pem", "cert.pem", "key.pem", "governance.p7s",
                 "permissions.p7s", "permissions_ca.cert.pem"):
        (enclave / name).write_text("not a real certificate\n")
    return root


def _start(ros_env, keystore, strategy):
    env = dict(ros_env, ROS_SECURITY_ENABLE="true", ROS_SECURITY_STRATEGY=strategy,
               ROS_SECURITY_KEYSTORE=str(keystore))
    return subprocess.run([sys.executable, "-m", "r2r_control.ros.controller_node",
                           "--ros-args", "--enclave", "/r2r"], env=env, capture_output=True,
                          text=True, timeout=60)


def test_enforced_security_is_refused_with_the_reason(ros_env, tmp_path):
    proc = _start(ros_env, _keystore(tmp_path / "keystore"), "Enforce")
    out = proc.stdout + proc.stderr
    print(out[-1500:])
    if proc.returncode == 0 or "security libraries" not in out:
        pytest.fail("Fast DDS seems to have DDS Security now: update the README section "
                    f"'Untrusted input' (exit {proc.returncode}):\n{out[-2000:]}")
    assert proc.returncode == 2, out
    assert "cannot create the node" in out and "-DSECURITY=ON" in out, out
    assert "Traceback" not in out, out
    assert "controller ready" not in out, out
