"""Child processes that end with the process that started them, started without fork hazards.

A `preexec_fn` runs Python in the forked child of a process whose other threads (Zenoh's,
Rerun's) held locks at the fork; its after-fork handlers run there too (Rerun registers
one that waits for threads the child does not have), and the child can wait for ever
before it ever execs. So the parent-death signal is set by a tiny launcher instead: a
fresh interpreter that asks the kernel for SIGTERM when its parent goes, checks the
parent is still there (it may have gone before the request), and execs the command in
place (same pid).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

_LAUNCHER = (
    "import ctypes, os, signal, sys\n"
    "try:\n"
    "    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG\n"
    "except (OSError, AttributeError):\n"
    "    pass\n"
    "if os.getppid() != int(sys.argv[1]):\n"
    "    os._exit(1)\n"
    "os.execvp(sys.argv[2], sys.argv[2:])\n"
)


def dies_with_parent(cmd: Sequence[str]) -> list[str]:
    """`cmd` wrapped so that the child gets SIGTERM when this process dies (Linux); pass it
    to subprocess.Popen without a preexec_fn."""
    if not sys.platform.startswith("linux"):
        return list(cmd)
    return [sys.executable, "-c", _LAUNCHER, str(os.getpid()), *cmd]


__all__ = ["dies_with_parent"]
