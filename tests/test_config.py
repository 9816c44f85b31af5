"""Chair profiles and parameters: validated once at load, errors name what and where."""

from __future__ import annotations

import copy
from dataclasses import dataclass

import pytest

from shared.config import (
    DEFAULT_CHAIR,
    ConfigError,
    Params,
    apply_overrides,
    load_chair,
    load_yaml,
    parse_chair,
    parse_sets,
    require,
)

RAW = load_yaml(DEFAULT_CHAIR)


def _with(path: str, value) -> dict:  # noqa: ANN001
    return apply_overrides(copy.deepcopy(RAW), {path: value}, "test.yaml")


def test_default_profile_loads_and_passes_a_0_80_m_doorway() -> None:
    chair = load_chair()
    assert [lp.name for lp in chair.layers] == ["legs", "body", "head"]
    for lp in chair.layers:
        assert lp.b < 0.40, f"{lp.name}: b = {lp.b:.3f} would not pass a 0.80 m doorway"
        assert lp.x >= lp.x_min
    # the footprint is about 1.1 m long and 0.65 m wide, track 0.54 m
    xs = [p[0] for poly in chair.layers[0].footprint for p in poly]
    ys = [p[1] for lp in chair.layers for poly in lp.footprint for p in poly]
    assert 1.0 <= max(xs) - min(xs) <= 1.2
    assert 0.6 <= max(ys) - min(ys) <= 0.7
    assert chair.drive.track == pytest.approx(0.54)


def test_l_outside_a_to_2a_names_layer_field_and_bound() -> None:
    with pytest.raises(ConfigError, match=r"layers\[0\] \(legs\)\.l: 1\.2 is outside \[a, 2a\)"):
        parse_chair(_with("layers.0.l", 1.2), "test.yaml")
    with pytest.raises(ConfigError, match=r"layers\[1\] \(body\)\.l: 0\.3 is outside"):
        parse_chair(_with("layers.1.l", 0.3), "test.yaml")


def test_x_below_the_eq_19_bound_is_refused_with_the_bound() -> None:
    # legs: a = 0.53, l = 0.90 -> b = sqrt(2*0.53*0.90 - 0.90^2) = sqrt(0.144) = 0.379473
    # speed_coeff = 1/10 = 0.1 -> x_min = 10*0.1 / ((0.53 - 0.379473) + 0.1) = 1/0.250527 = 3.9916
    with pytest.raises(ConfigError, match=r"legs\)\.x: 3\.5 is below the eq 19 bound .* = 3\.9916"):
        parse_chair(_with("layers.0.x", 3.5), "test.yaml")


def test_overlapping_or_unordered_bands_are_refused() -> None:
    with pytest.raises(ConfigError, match=r"layers\[1\] \(body\)\.z: .* overlaps"):
        parse_chair(_with("layers.1.z", [0.40, 1.0]), "test.yaml")
    raw = copy.deepcopy(RAW)
    raw["layers"] = [raw["layers"][1], raw["layers"][0], raw["layers"][2]]
    with pytest.raises(ConfigError, match="overlaps or is below"):
        parse_chair(raw, "test.yaml")


@pytest.mark.parametrize("field", ["a", "friction", "k_f"])
def test_non_positive_sizes_are_refused(field: str) -> None:
    with pytest.raises(ConfigError, match=rf"legs\)\.{field}: must be > 0"):
        parse_chair(_with(f"layers.0.{field}", 0.0), "test.yaml")


def test_bad_drive_and_sensor_values_name_the_field() -> None:
    with pytest.raises(ConfigError, match=r"test.yaml: drive.track: must be > 0"):
        parse_chair(_with("drive.track", -0.5), "test.yaml")
    with pytest.raises(ConfigError, match=r"sensors.depth.range: low 5.0 must be below"):
        parse_chair(_with("sensors.depth.range", [5.0, 4.0]), "test.yaml")
    with pytest.raises(ConfigError, match=r"drive.max_speed: expected a finite number"):
        parse_chair(_with("drive.max_speed", "fast"), "test.yaml")


def test_unreadable_and_invalid_files_name_the_file(tmp_path) -> None:  # noqa: ANN001
    with pytest.raises(ConfigError, match="nope.yaml: cannot read"):
        load_chair(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("layers: [unclosed")
    with pytest.raises(ConfigError, match=r"bad.yaml:1: not valid YAML: expected ',' or '\]'"):
        load_chair(bad)


def test_overrides_reach_nested_keys_and_name_missing_ones() -> None:
    chair = load_chair(overrides={"drive.max_speed": 0.8, "layers.0.k_f": 0.2})
    assert chair.drive.max_speed == 0.8 and chair.layers[0].k_f == 0.2
    with pytest.raises(ConfigError, match="no key 'nope'"):
        load_chair(overrides={"nope.x": 1})
    assert parse_sets(["a.b=1", "mode=dlaff2d", "on=true"]) == {
        "a.b": 1,
        "mode": "dlaff2d",
        "on": True,
    }
    with pytest.raises(ConfigError, match="expected key=value"):
        parse_sets(["justakey"])


@dataclass
class _P(Params):
    gain: float = 1.0
    count: int = 3
    name: str = "a"
    enabled: bool = True

    def validate(self) -> None:
        require(self.gain >= 0, "gain", f"must be >= 0, got {self.gain}")


def test_params_update_is_atomic_and_typed() -> None:
    p = _P()
    p.update({"gain": 2, "count": 5})
    assert p.gain == 2.0 and isinstance(p.gain, float) and p.count == 5
    with pytest.raises(ConfigError, match="gain: must be >= 0"):
        p.update({"count": 9, "gain": -1})
    assert p.count == 5 and p.gain == 2.0, "a refused update changes nothing"
    with pytest.raises(ConfigError, match="count: expected a whole number"):
        p.update({"count": 1.5})
    with pytest.raises(ConfigError, match="enabled: expected true or false"):
        p.update({"enabled": 1})
    with pytest.raises(ConfigError, match="bogus: unknown parameter"):
        p.update({"bogus": 1})


def test_several_depth_cameras_load_in_order_with_their_masts() -> None:
    wide = load_chair(DEFAULT_CHAIR.parent / "wide-view.yaml")
    assert [c.name for c in wide.cameras] == ["head", "left", "right"]
    assert wide.depth is wide.cameras[0] and wide.depth.mast is not None
    assert wide.depth.mast.z_max < wide.depth.mount.xyz[2]  # under the camera
    assert load_chair().depth.name == "depth"  # a single mapping keeps the old name


def test_bad_camera_entries_name_the_camera_and_the_key() -> None:
    cams = copy.deepcopy(RAW["sensors"]["depth"])
    two = [cams, dict(cams, name="depth")]
    with pytest.raises(ConfigError, match=r"sensors.depth: duplicate camera names"):
        parse_chair(_with("sensors.depth", two), "test.yaml")
    with pytest.raises(
        ConfigError, match=r"sensors.depth\[1\] \(a/b\).name: expected a string matching"
    ):
        parse_chair(_with("sensors.depth", [cams, dict(cams, name="a/b")]), "test.yaml")
    with pytest.raises(ConfigError, match=r"sensors.depth\[1\] \(b\).range: low"):
        parse_chair(_with("sensors.depth", [cams, dict(cams, name="b", range=[3, 1])]), "test.yaml")
    with pytest.raises(ConfigError, match=r"sensors.depth.mast.height: unknown key"):
        parse_chair(_with("sensors.depth.mast", {"radius": 0.02, "height": 1}), "test.yaml")
    with pytest.raises(ConfigError, match=r"sensors.depth.mast.radius: must be > 0"):
        parse_chair(_with("sensors.depth.mast", {"radius": 0, "z": [0.4, 1.6]}), "test.yaml")
    with pytest.raises(ConfigError, match=r"sensors.depth: an empty list"):
        parse_chair(_with("sensors.depth", []), "test.yaml")


def test_odometry_noise_is_bounded_and_zero_by_default() -> None:
    raw = copy.deepcopy(RAW)
    del raw["odometry"]
    assert parse_chair(raw, "test.yaml").odometry.exact
    with pytest.raises(ConfigError, match=r"odometry.drift: unknown key \(known: scale_sigma"):
        parse_chair(_with("odometry.drift", 0.1), "test.yaml")
    with pytest.raises(ConfigError, match=r"odometry.slip: must be <= 1"):
        parse_chair(_with("odometry.slip", 1.5), "test.yaml")
    with pytest.raises(ConfigError, match=r"odometry.noise_sigma: must be >= 0"):
        parse_chair(_with("odometry.noise_sigma", -0.1), "test.yaml")
    with pytest.raises(ConfigError, match=r"odometry.scale_sigma: must be <= 0.2"):
        parse_chair(_with("odometry.scale_sigma", 0.5), "test.yaml")
