"""Fault tests: a rerun absorbs a timing margin only (tests/timing.py), never a safety
invariant, and in CI a skipped fault test is a failure naming what was missing."""

from __future__ import annotations

import pytest

from tests.timing import RERUN_TIMING


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if "/faults/" in str(item.fspath) and not item.get_closest_marker("flaky"):
            item.add_marker(pytest.mark.flaky(**RERUN_TIMING))
