"""wiros.secret_env.take_env_secret: the value leaves os.environ and the kernel's view of the environment block."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

CHILD = textwrap.dedent("""
    import os, sys
    from wiros.secret_env import take_env_secret
    value = take_env_secret("WIROS_TEST_SECRET")
    block = open("/proc/self/environ", "rb").read()
    print(value, "WIROS_TEST_SECRET" in os.environ, block.count(b"hunter2-zz"), block.count(b"keep-me-zz"),
          b"WIROS_TEST_SECRET=**********\\0" in block, b"NOT_WIROS_TEST_SECRET=hunter2-zz" in block, flush=True)
    print(take_env_secret("WIROS_TEST_SECRET"), flush=True)
""")


@pytest.mark.skipif(not os.path.exists("/proc/self/environ"), reason="needs Linux /proc")
def test_secret_is_gone_from_environ_and_proc_but_neighbours_stay():
    env = dict(os.environ, WIROS_TEST_SECRET="hunter2-zz", OTHER="keep-me-zz", NOT_WIROS_TEST_SECRET="hunter2-zz")
    out = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    first, second = out.stdout.splitlines()
    # value returned; unset; only the look-alike variable still holds the string; the neighbour is untouched
    assert first.split() == ["hunter2-zz", "False", "1", "1", "True", "True"]
    assert second == "None"
