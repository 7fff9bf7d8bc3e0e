"""Child processes that must not outlive the process that started them."""

from __future__ import annotations

import os
import signal
import subprocess
import sys


def die_with_parent(parent_pid: int) -> bool:
    """Have the kernel send SIGTERM to this process when its parent ends (Linux: PR_SET_PDEATHSIG),
    however the parent ends. False when the parent is already gone (checked after the prctl, so a
    parent that died before it is seen)."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGTERM))
    return os.getppid() == parent_pid


def stop_child(process: subprocess.Popen[bytes], timeout_s: float = 10.0) -> None:
    """SIGTERM, and SIGKILL if it has not ended within `timeout_s`; returns once it has ended."""
    process.terminate()
    try:
        process.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
