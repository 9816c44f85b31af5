"""`python -m tools.warm`: compile every numba kernel into its on-disk cache, once.

`make setup` runs it, so that no service compiles on its first frame and no test waits
for the compiler: a cold compile of all kernels takes about a minute of CPU on this
machine, a cached load about a second. The sim's and the arbiter's kernels compile when
their `warm_up` calls them with the argument types the services pass; perception's have
explicit signatures and compile when imported.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable


def _sim() -> None:
    from services.sim import kernels

    kernels.warm_up()


def _perception() -> None:
    from services.perception import kernels  # noqa: F401  (compiled on import)


def _arbiter() -> None:
    from services.arbiter.predictive import warm_up
    from shared.config import load_chair

    warm_up(load_chair())


STEPS: tuple[tuple[str, Callable[[], None]], ...] = (
    ("sim", _sim),
    ("perception", _perception),
    ("arbiter", _arbiter),
)


def main() -> int:
    for name, step in STEPS:
        t0 = time.perf_counter()
        step()
        print(f"warm: {name} kernels in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
