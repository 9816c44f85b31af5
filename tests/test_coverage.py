"""`forcefield coverage`: degrees of bearing each layer is observed at, the chair in the way.

By hand, for the default chair: the LIDAR sits at (0.62, 0, 0.25) between the footrests,
and the base's front face (x = 0.55, |y| <= 0.31) stops its beams beyond the corner. A
point 1 m from f1 at bearing t is seen while the beam to it passes the corner (0.55, 0.31):
sin t = -4.4286 (cos t - 0.62) (the beam's slope 0.31 / -0.07), so cos t = 0.4145,
t = 65.5 deg. The camera sees nothing of the legs band within 1 m (the user's head hides
it): the legs layer at 1 m is observed over 2 x 65.5 = 131 deg.
"""

from __future__ import annotations

import json

import pytest

from shared.config import DEPLOY_DIR, load_chair
from tests.procs import forcefield
from tools.coverage import coverage

RADII = ("0.3", "0.6", "1.0", "2.0")


@pytest.fixture(scope="module")
def default() -> dict:
    return coverage(load_chair())


def test_legs_at_one_metre_are_seen_as_far_as_the_base_lets_the_lidar(default: dict) -> None:
    assert default["layers"]["legs"]["1.0"] == pytest.approx(131.0, abs=2.0)
    # were the chair transparent, the LIDAR's 270 deg and the camera would see more
    assert default["without_chair"]["legs"]["1.0"] > 200.0
    # at 0.3 m every layer is inside the chair or hidden by it
    assert all(default["layers"][n]["0.3"] == 0.0 for n in ("legs", "body"))


def test_every_bearing_is_counted_once(default: dict) -> None:
    for name in ("legs", "body", "head"):
        for r in RADII:
            total = (
                default["layers"][name][r]
                + default["occluded"][name][r]
                + default["inside_chair"][name][r]
            )
            assert total <= 360.0
            assert default["without_chair"][name][r] >= default["layers"][name][r]


def test_the_wide_view_sees_more_in_every_layer(default: dict) -> None:
    wide = coverage(load_chair(DEPLOY_DIR / "chairs" / "wide-view.yaml"))
    assert [c["name"] for c in wide["cameras"]] == ["head", "left", "right"]
    for name in ("legs", "body", "head"):
        for r in RADII:
            assert wide["layers"][name][r] >= default["layers"][name][r], (name, r)
    assert wide["layers"]["body"]["1.0"] > 200.0 > default["layers"]["body"]["1.0"]


def test_cli_json_and_report(tmp_path) -> None:  # noqa: ANN001
    r = forcefield("coverage", "--json", "--report", str(tmp_path), timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out["layers"]) == {"legs", "body", "head"}
    assert set(out["layers"]["legs"]) == set(RADII)
    # the user fills 35 % of the default camera's image on its 1.80 m mount (README)
    assert out["cameras"][0]["pixels_on_chair"] == pytest.approx(0.35, abs=0.02)
    assert "legs   0.00-0.45" in r.stderr  # the table
    for name in ("legs", "body", "head"):
        png = tmp_path / f"coverage-{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20000
    assert json.loads((tmp_path / "coverage.json").read_text())["layers"] == out["layers"]
    bad = forcefield("coverage", "--chair", str(tmp_path / "nope.yaml"), timeout=60)
    assert bad.returncode == 2 and "nope.yaml" in bad.stderr
