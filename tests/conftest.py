"""Shared fixtures, the rerun policy and CI's rule that a fault test may not be skipped."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.procs import Stack
from tests.timing import TIMING_ERRORS

pytest_plugins = ["pytester"]


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[Stack]:
    s = Stack(tmp_path)
    try:
        yield s
    finally:
        s.close()


def in_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("true", "1", "yes")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """A rerun may absorb a timing margin, never a safety invariant: every `flaky` marker
    must rerun on TimingMargin (or a subprocess timeout) alone (tests/timing.py)."""
    for item in items:
        for mark in item.iter_markers("flaky"):
            only = mark.kwargs.get("only_rerun")
            only = [only] if isinstance(only, type) else only
            if not only or any(o not in TIMING_ERRORS for o in only):
                raise pytest.UsageError(
                    f"{item.nodeid}: a rerun must be limited to timing margins:"
                    " @pytest.mark.flaky(**tests.timing.RERUN_TIMING)"
                )


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Iterator[None]:
    """In CI (CI=true, as .ci/run sets it) a skipped fault test fails, with its reason
    (the tool that was missing): a green CI means every fault test ran."""
    outcome = yield
    rep = outcome.get_result()
    if rep.skipped and in_ci() and "/faults/" in str(item.fspath) and not hasattr(rep, "wasxfail"):
        reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
        rep.outcome = "failed"
        rep.longrepr = f"CI: a fault test may not be skipped; it was: {reason}"
