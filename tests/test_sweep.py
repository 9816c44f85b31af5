"""`forcefield sweep`: a grid of tunings, each point a full evaluation; clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.samples import hall
from tools.evaluate import MODES, PARTICIPANTS
from tools.sweep import main, pareto


@pytest.mark.parametrize(
    ("grid", "named"),
    [
        (["legs.kf=0.1"], ["'legs.kf'", "no key 'kf'", "k_f"]),
        (["arms.a=0.5"], ["'arms.a'", "legs, body, head"]),
        (["arbiter.warp=1"], ["'arbiter.warp'", "perception_timeout"]),
        (["drive=1"], ["'drive'"]),
        (["drive.max_speed=1,"], ["empty value"]),
        (["legs=0.1"], ["'legs'"]),
        (["layers.0=0.1"], ["is a section", "k_f"]),
        (["legs.l=0.5,2.0"], ["grid point legs.l=0.5", "eq 9"]),
        (["arbiter.perception_timeout=-1"], ["grid point arbiter.perception_timeout=-1", "> 0"]),
        ([], ["no parameters"]),
    ],
)
def test_a_bad_grid_is_refused_naming_what(
    grid: list[str], named: list[str], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main([*grid, "--report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    for text in named:
        assert text in err, (text, err)
    assert not list(tmp_path.iterdir())  # nothing ran, nothing written


def test_pareto_keeps_the_points_no_other_beats_on_both() -> None:
    def pt(overhead: float | None, collisions: float) -> dict:
        return {"modes": {"m": {"time_overhead_pct": overhead, "collisions_per_run": collisions}}}

    points = [pt(10, 1.0), pt(20, 0.5), pt(15, 1.0), pt(30, 0.5), pt(5, 2.0), pt(None, 0.0)]
    # 2 loses to 0 (slower, as many); 3 to 1; 5 has no overhead (no completed pair)
    assert pareto(points, "m") == [0, 1, 4]


def test_a_small_sweep_runs_every_point_and_draws_the_trade_off(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    course = hall(tmp_path, 2.2)
    report = tmp_path / "report"
    args = ["legs.k_f=0.12,0.3", "--course", course, "--runs", "1", "--no-library"]
    assert main([*args, "--jobs", "2", "--json", "--report", str(report)]) == 0
    out, err = capsys.readouterr()
    result = json.loads(out)
    points = result["points"]
    assert [p["values"] for p in points] == [{"legs.k_f": 0.12}, {"legs.k_f": 0.3}]
    assert [p["baseline"] for p in points] == [True, False]  # 0.12 is the profile's own
    assert result["runs_total"] == 2 * len(PARTICIPANTS) * len(MODES)
    # the unassisted runs do not see the field; the assisted ones feel its steepness
    assert points[0]["modes"]["none"] == points[1]["modes"]["none"]
    assert points[0]["modes"]["dlaff3d"]["override"] != points[1]["modes"]["dlaff3d"]["override"]
    for m, front in result["pareto"].items():
        assert front and set(front) <= {0, 1}, m
    assert (
        f"sweep: {result['runs_total']}/{result['runs_total']} done" in err
        and "Pareto front, dlaff3d" in err
    )
    png = (report / "pareto.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert "legs.k_f" in (report / "sweep.md").read_text()
    assert json.loads((report / "sweep.json").read_text())["points"] == points
