"""`forcefield bench --json`: the brief's keys, each beside its baseline (no timing asserted)."""

from __future__ import annotations

import json
from pathlib import Path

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
    for k in ("predictive_ms", "predictive_dlaff3d_ms", "memory_ms", "remembered_ms"):
        assert isinstance(out[k], float) and out[k] > 0, k
    assert out["predictive_points"] >= 19_990 and out["memory_points"] <= 20_000
    assert out["predictive_ms"] == max(
        out[f"predictive_{c}_ms"] for c in ("clear", "deflect", "blocked")
    )
    assert out["memory_over_period"] == pytest.approx(
        out["memory_ms"] / out["frame_period_ms"], abs=1e-3
    )
    assert out["remembered_over_period"] == pytest.approx(
        out["remembered_ms"] / out["frame_period_ms"], abs=1e-3
    )
    assert "sim_rtf" not in out  # --only leaves the other sections out


def test_bench_refuses_an_unknown_section_naming_it() -> None:
    r = forcefield("bench", "--only", "perception,warp", timeout=60)
    assert r.returncode != 0 and "warp" in r.stderr


def test_bench_scaling_draws_every_curve_with_its_fit_and_budgets(tmp_path: Path) -> None:
    """A tiny grid (two points a curve, two chairs on the router): the shape of the output."""
    plot = tmp_path / "scaling.png"
    r = forcefield("bench", "--scaling", "--quick", "--json", "--plot", str(plot), timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    names = {
        "raycast_obstacles",
        "raycast_resolution",
        "perception_resolution",
        "perception_beams",
        "arbiter_bins",
        "bus_chairs",
    }
    assert set(out["curves"]) == names
    for c in out["curves"].values():
        assert c["budgets"] and len(c["x"]) == 2, c["name"]
        for label, s in c["series"].items():
            assert all(v is not None and v > 0 for v in s["ms"]), (c["name"], label)
            assert s["fit"]["exponent"] is not None and s["fit"]["growth"]
            assert len(s["crossings"]) == len(c["budgets"])
    assert out["curves"]["raycast_resolution"]["x"] == [160 * 120, 320 * 240]
    bus = out["curves"]["bus_chairs"]["points"]
    assert [p["chairs"] for p in bus] == [1, 2]
    # the second chair's message load went through the router and back
    assert bus[1]["load_mb_s_in"] > 10 and bus[1]["load_delivered"] > 0.9
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads(plot.with_suffix(".json").read_text())["curves"].keys() == names
    assert "scaling: bus, 2 chairs" in r.stderr  # progress
    assert "sim_rtf" not in out  # the default sections are not run


def test_bench_scaling_refuses_an_unknown_section() -> None:
    r = forcefield("bench", "--scaling", "--only", "raycast,warp", timeout=60)
    assert r.returncode == 2 and "warp" in r.stderr
