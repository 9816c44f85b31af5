"""Fault tests time real processes on a shared 2-core machine: a figure can miss its margin
when the machine stalls for a moment, while a real fault fails every time. So each test
here gets two more tries (pytest-rerunfailures); a rerun shows in the summary (-ra)."""

from __future__ import annotations

import pytest


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if "/faults/" in str(item.fspath) and not item.get_closest_marker("flaky"):
            item.add_marker(pytest.mark.flaky(reruns=2))
