"""The rerun policy itself: a rerun absorbs a timing margin, never a safety invariant.

Inner pytest runs (pytester) with this project's conftest rules: a fault test whose
safety assertion fails once fails the run at once, with no rerun; one whose timing margin
is missed once passes on the rerun, and the summary says it was rerun; a `flaky` marker
that would rerun anything else is refused; in CI a skipped fault test is a failure that
names what was missing.
"""

from __future__ import annotations

from pathlib import Path

import pytest

CONFTEST = (Path(__file__).parent / "conftest.py").read_text()
FAULTS_CONFTEST = (Path(__file__).parent / "faults" / "conftest.py").read_text()

FAULT_TESTS = """
from pathlib import Path
from tests.timing import margin

def _once(name):
    flag = Path(__file__).with_name(name)
    first = not flag.exists()
    flag.write_text("x")
    return first

def test_safety_fails_on_the_first_run():
    assert not _once("safety.flag"), "the motor followed a stale command"

def test_timing_margin_is_rerun():
    margin(not _once("timing.flag"), "stopped 400 ms after the last command (margin 270)")

def test_skipped_for_a_missing_tool():
    import pytest
    pytest.skip("toxiproxy-server not built")
"""


def _project(pytester: pytest.Pytester) -> None:
    pytester.makeconftest(CONFTEST.replace('pytest_plugins = ["pytester"]', ""))
    faults = pytester.mkpydir("faults")
    (faults / "conftest.py").write_text(FAULTS_CONFTEST)
    (faults / "test_example.py").write_text(FAULT_TESTS)


def test_a_safety_failure_is_never_rerun_a_timing_margin_is(
    pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("CI", raising=False)
    _project(pytester)
    result = pytester.runpytest("-p", "rerunfailures", "-raR", "faults")
    result.assert_outcomes(passed=1, failed=1, skipped=1)
    assert result.parseoutcomes().get("rerun") == 1  # the timing margin's, and only it
    result.stdout.fnmatch_lines(["*RERUN*test_timing_margin_is_rerun*"])
    assert "RERUN faults/test_example.py::test_safety" not in result.stdout.str()


def test_in_ci_a_skipped_fault_test_fails_naming_what_was_missing(
    pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CI", "true")
    _project(pytester)
    result = pytester.runpytest("-p", "rerunfailures", "faults", "-k", "skipped")
    result.assert_outcomes(failed=1)
    result.stdout.fnmatch_lines(["*may not be skipped*toxiproxy-server not built*"])


def test_a_rerun_of_anything_but_a_timing_margin_is_refused(pytester: pytest.Pytester) -> None:
    _project(pytester)
    pytester.makepyfile(
        test_bad="""
import pytest

@pytest.mark.flaky(reruns=3)
def test_hides_everything():
    pass
"""
    )
    result = pytester.runpytest("-p", "rerunfailures", "test_bad.py")
    assert result.ret != 0
    result.stderr.fnmatch_lines(["*a rerun must be limited to timing margins*"])
