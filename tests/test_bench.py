"""`forcefield bench --json`: the brief's keys, each beside its baseline (no timing asserted)."""

from __future__ import annotations

import json

import pytest

from tests.procs import forcefield


def test_bench_json_carries_the_figures_and_their_baselines() -> None:
    r = forcefield(
        "bench", "--json", "--only", "perception,arbiter,predictive,raycast", timeout=300
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for k in ("perception_ms", "frame_period_ms", "arbiter_ms", "raycast_ms"):
        assert isinstance(out[k], float) and out[k] > 0, k
    assert out["frame_period_ms"] == pytest.approx(1000 / 30)
    assert out["perception_over_period"] == pytest.approx(
        out["perception_ms"] / out["frame_period_ms"], abs=1e-3
    )
    assert out["resolution"] == [640, 480] and out["perception_beams"] == 720
    # the predictive mode's: 20,000 remembered points, beside DLAFF and the frame period
    for k in ("predictive_ms", "predictive_dlaff3d_ms", "memory_ms"):
        assert isinstance(out[k], float) and out[k] > 0, k
    assert out["predictive_points"] >= 19_990 and out["memory_points"] <= 20_000
    assert out["predictive_ms"] == max(
        out[f"predictive_{c}_ms"] for c in ("clear", "deflect", "blocked")
    )
    assert out["memory_over_period"] == pytest.approx(
        out["memory_ms"] / out["frame_period_ms"], abs=1e-3
    )
    assert "sim_rtf" not in out  # --only leaves the other sections out


def test_bench_refuses_an_unknown_section_naming_it() -> None:
    r = forcefield("bench", "--only", "perception,warp", timeout=60)
    assert r.returncode != 0 and "warp" in r.stderr
