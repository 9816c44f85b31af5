"""The `forcefield` command."""

import sys


def main(argv: list[str] | None = None) -> int:
    print("forcefield: not yet", file=sys.stderr)
    return 2
