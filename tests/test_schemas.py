"""What people write is checked against declared schemas: the file, the line, the key, and
the nearest valid name; nothing starts on a typo; editors get the same schemas as JSON."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from services.sensors.__main__ import device_config
from shared.config import ConfigError, load_chair
from shared.scenario import SCENARIO_DIR
from tests.procs import REPO, forcefield, free_port
from tools.schemas import SCHEMAS, path_of, text
from tools.up import load_stack

TYPO_SCENARIO = """\
name: typo
world: {size: [6.0, 4.0], walls: true}
obstacels:
  - {name: crate, box: {center: [3.0, 0.0], size: [0.5, 0.5]}, z: [0.0, 0.6]}
start: [1.0, 0.0, 0.0]
route: [[1.0, 0.0], [5.0, 0.0]]
goal: {center: [4.5, 0.0], radus: 0.3}
"""


@pytest.mark.parametrize("kind", list(SCHEMAS))
def test_published_json_schemas_are_what_the_models_make(kind: str) -> None:
    assert path_of(kind).read_text() == text(kind), (
        f"{path_of(kind)} is out of date: run `forcefield schema --write`"
    )


def test_every_shipped_file_names_its_schema_for_editors() -> None:
    files = {
        "scenario": sorted(SCENARIO_DIR.glob("*.yaml")),
        "chair": sorted((REPO / "deploy" / "chairs").glob("*.yaml")),
        "stack": sorted((REPO / "deploy" / "stacks").glob("*.yaml")),
        "devices": sorted((REPO / "deploy" / "devices").glob("*.yaml")),
    }
    own = {REPO / "deploy" / "devices" / "ros2.yaml": "ros2"}  # a service's own settings
    for kind, paths in files.items():
        assert paths
        for p in paths:
            first = p.read_text().splitlines()[0]
            rel = os.path.relpath(path_of(own.get(p, kind)), p.parent)
            assert first == f"# yaml-language-server: $schema={rel}", (
                f"{p}: first line should be `# yaml-language-server: $schema={rel}`"
            )


def test_a_typo_in_a_chair_profile_names_the_line_and_the_nearest_key(tmp_path: Path) -> None:
    src = (REPO / "deploy" / "chairs" / "default.yaml").read_text()
    f = tmp_path / "chair.yaml"
    f.write_text(src.replace("    k_f: 0.12\n", "    kf: 0.12\n", 1))
    line = next(i for i, t in enumerate(f.read_text().splitlines(), 1) if t == "    kf: 0.12")
    with pytest.raises(ConfigError) as exc:
        load_chair(f)
    msg = str(exc.value)
    assert f"{f}:{line}: layers[0] (legs).kf: unknown key (did you mean 'k_f'?)" in msg
    assert "layers[0] (legs).k_f: missing" in msg


def test_a_set_value_is_named_as_the_set_item_not_a_line() -> None:
    with pytest.raises(ConfigError) as exc:
        load_chair(overrides={"drive.max_sped": 0.8})
    assert "(--set chair.drive.max_sped=0.8): drive.max_sped: unknown key" in str(exc.value)
    assert "did you mean 'max_speed'?" in str(exc.value)
    with pytest.raises(ConfigError, match=r"--set chair.drive.max_speed=-1\): .*must be > 0"):
        load_chair(overrides={"drive.max_speed": -1})


def test_stack_profile_errors_name_the_line_and_the_nearest_name(tmp_path: Path) -> None:
    f = tmp_path / "mine.yaml"
    cases = [
        ("  - {name: arbitr}\n", "services[0] (arbitr).name: no service 'arbitr'", "'arbiter'"),
        ("  - {name: sim, arg: [x]}\n", "services[0] (sim).arg: unknown key", "'args'"),
        ("  - {name: view, when: veiw_flag}\n", "services[0] (view).when:", "'view_flag'"),
        (
            "  - {name: sim, args: ['{scenaro}']}\n",
            "services[0] (sim).args: unknown field",
            "'scenario'",
        ),
        ("  - {name: motor, on_exit: respwan}\n", "services[0] (motor).on_exit:", "'respawn'"),
    ]
    for entry, where, nearest in cases:
        f.write_text("name: mine\nservices:\n" + entry)
        with pytest.raises(ConfigError) as exc:
            load_stack(str(f), {})
        msg = str(exc.value)
        assert msg.startswith(f"{f}:3: {where}"), msg
        assert f"did you mean {nearest}?" in msg, msg


def test_a_devices_profile_typo_names_the_file_line_and_key(tmp_path: Path) -> None:
    f = tmp_path / "devices.yaml"
    f.write_text("lidar:\n  port: /dev/x\n  bauds: 115200\ndepth: off\n")
    with pytest.raises(
        ConfigError, match=rf"{f}:3: lidar.bauds: unknown key \(did you mean 'baud'"
    ):
        device_config({"devices": str(f)})
    f.write_text("lidar: {port: /dev/x}\ndpeth: off\n")
    with pytest.raises(ConfigError, match=rf"{f}:2: dpeth: unknown key \(did you mean 'depth'"):
        device_config({"devices": str(f)})


def test_service_check_refuses_typos_in_its_config_file_and_sets(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from services.arbiter.__main__ import main as arbiter

    f = tmp_path / "arbiter.yaml"
    f.write_text("chair_id: c1\nparams:\n  mdoe: none\n")
    assert arbiter(["--config", str(f), "--check"]) == 2
    err = capsys.readouterr().err
    assert f"{f}:3: params.mdoe: unknown parameter (did you mean 'mode'?)" in err
    assert arbiter(["--set", "mode=dlaff2", "--check"]) == 2
    assert "mode" in capsys.readouterr().err
    assert arbiter(["--set", "mode=dlaff2d", "--check"]) == 0


def _up(*args: str):  # noqa: ANN202
    port = free_port()
    return forcefield(
        "up",
        *args,
        "--endpoint",
        f"tcp/127.0.0.1:{port}",
        "--chair-id",
        f"schema{port}",
        "--record",
        "off",
        "--view",
        "off",
    )


def test_up_refuses_a_set_for_a_service_not_in_the_stack_before_starting_anything() -> None:
    r = _up("--set", "arbitr.mode=none")
    assert r.returncode == 2
    assert "--set arbitr.mode=none: no service 'arbitr' in this stack" in r.stderr
    assert "did you mean 'arbiter'?" in r.stderr
    assert "up: starting" not in r.stderr


def test_up_and_trial_refuse_a_typod_scenario_with_the_error(tmp_path: Path) -> None:
    f = tmp_path / "typo.yaml"
    f.write_text(TYPO_SCENARIO)
    r = _up("--scenario", str(f), "--set", "arbiter.mod=none")
    assert r.returncode == 2
    assert f"{f}:3: obstacels: unknown key (did you mean 'obstacles'?)" in r.stderr
    assert "--set mod: unknown key (did you mean 'mode'?)" in r.stderr
    assert "up: starting" not in r.stderr
    t = forcefield("trial", "--scenario", str(f), "--runs", "1")
    assert t.returncode == 2
    assert f"{f}:7: goal.radus: unknown key (did you mean 'radius'?)" in t.stderr
    assert "None" not in t.stderr


def test_a_yaml_alias_loop_is_an_error_naming_the_file(tmp_path: Path) -> None:
    from shared.scenario import load_scenario

    f = tmp_path / "loop.yaml"
    f.write_text(TYPO_SCENARIO.replace("obstacels:\n", "obstacles: &o [*o]\nunused:\n"))
    with pytest.raises(ConfigError, match=rf"{f}:1: contains itself"):
        load_scenario(f)
