import platform
import subprocess
import sys

import pytest

CODE = "from fleet_rl.memory import keep_freed_memory as k; print(k(), k())"


def _run(**env):
    import os

    out = subprocess.run(
        [sys.executable, "-c", CODE], capture_output=True, text=True, env={**os.environ, **env}, check=True
    )
    return out.stdout.split()


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's mallopt")
def test_keep_freed_memory_applies_once_per_process():
    assert _run() == ["True", "True"]


def test_keep_freed_memory_can_be_turned_off():
    assert _run(FLEET_RL_MALLOC="default") == ["False", "False"]
