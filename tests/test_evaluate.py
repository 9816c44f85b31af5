"""evaluate's tables and headline carry every mode, the predictive one beside the paper's."""

from __future__ import annotations

from tools import evaluate as ev


def run(mode: str, time_s: float, collisions: int, completed: bool = True) -> dict:
    return {
        "mode": mode,
        "time_s": time_s,
        "completed": completed,
        "collisions": [{"layer": "legs", "in_view": True}] * collisions,
        "override": 0.0,
    }


def test_table_and_headline_have_the_predictive_mode_beside_the_paper_ones() -> None:
    assert ev.MODES == ("none", "dlaff2d", "dlaff3d", "predictive")
    times = {"none": 20.0, "dlaff2d": 30.0, "dlaff3d": 34.0, "predictive": 22.0}
    hits = {"none": 3, "dlaff2d": 1, "dlaff3d": 1, "predictive": 0}
    by = {(name, 1, m): run(m, times[m], hits[m]) for name, _ in ev.PARTICIPANTS for m in ev.MODES}
    rows = ev.table_rows(by, 1)
    assert rows[0]["pct_3d_vs_none"] == 70.0 and rows[0]["pct_p_vs_none"] == 10.0
    cells = ev.render_table(rows)
    assert cells[0][-3:] == ["P time", "P coll.", "% (tP-tNA)/tNA"]
    assert cells[1][-3:] == ["22.0", "0", "10.0"]
    course = {m: [by[(n, 1, m)] for n, _ in ev.PARTICIPANTS] for m in ev.MODES}
    result = {m: ev.mode_stats(course[m]) for m in ev.MODES}
    for m in ev.MODES[1:]:
        ev.compare(course["none"], course[m], result[m], result["none"])
    assert result["predictive"]["collision_reduction_pct"] == 100.0
    assert result["predictive"]["time_overhead_pct"] == 10.0
    text = ev.headline(result)
    assert "time overhead, P vs none" in text and "18/6/6/0" in text
