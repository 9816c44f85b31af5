"""Timing margins, kept apart from safety invariants, so that a rerun can absorb only them.

The fault tests time real processes on a shared 2-core machine: a figure (how long until
the motor stops following, how long until the stack drives again) can miss its margin when
the machine stalls, while a real fault fails every time. `margin(cond, msg)` raises
TimingMargin for such a figure; the fault tests are rerun (pytest-rerunfailures, two more
tries) on a TimingMargin and on nothing else (tests/conftest.py). Every other failed
assertion, and so every safety invariant (no motor output following a stale command, no
forged command delivered, no access-control leak: checked on the services' own stamps,
which a stall cannot fake), fails the run the first time.
"""

from __future__ import annotations

import subprocess


class TimingMargin(AssertionError):
    """A figure missed its margin on top of the contract: the machine, or a fault."""


def margin(cond: bool, msg: object = "") -> None:
    if not cond:
        raise TimingMargin(str(msg))


# a subprocess that ran past its timeout is a timing margin too (a loaded machine, or a hang,
# which fails every try)
TIMING_ERRORS = (TimingMargin, subprocess.TimeoutExpired)
RERUN_TIMING = {"reruns": 2, "only_rerun": list(TIMING_ERRORS)}
