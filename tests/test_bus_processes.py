"""The foundation across process boundaries: router + services as real processes."""

from __future__ import annotations

import json
import queue
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh

from shared import messages
from shared.bus import DEFAULT_ZENOH_CONFIG
from shared.messages import Envelope
from shared.types import JoystickDemand
from tests.procs import REPO, Stack, forcefield


def _publish_joystick(stack: Stack, demand: JoystickDemand, seq: int) -> None:
    payload = messages.encode("joystick", messages.joy(demand, time.time_ns()))
    env = Envelope(seq, time.time_ns(), b"test-joystick-00")
    stack.client().put(stack.key("joystick"), payload, attachment=env.pack())


def _commands_for_a_joystick(stack: Stack, *arbiter_args: str, samples: int = 10) -> list:
    """Router and arbiter up; `samples` joystick samples (speed 0.5) in; the commands that
    came out up to and including the first that carries the demand."""
    stack.start("router")
    stack.start("arbiter", *arbiter_args)
    stack.wait_alive("router", "arbiter")
    got: queue.Queue = queue.Queue()
    sub = stack.client().declare_subscriber(
        stack.key("arbiter/command"), lambda s: got.put(s.payload.to_bytes())
    )
    time.sleep(0.3)
    for seq in range(1, samples + 1):
        _publish_joystick(stack, JoystickDemand(speed=0.5, turn=0.0, source="test"), seq)
        time.sleep(0.02)
    cmds: list = []
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline and not any(c.demand_left > 0 for c in cmds):
        cmds.append(messages.decode("arbiter/command", got.get(timeout=3)))
    sub.undeclare()
    return cmds


def test_a_joystick_message_crosses_router_and_arbiter(stack: Stack) -> None:
    cmds = _commands_for_a_joystick(stack, "--set", "mode=none")
    moving = [c for c in cmds if c.left > 0]
    assert moving, "no command with the joystick's demand came back"
    # mode none: v = 0.5 * max_speed 1.2 = 0.6 m/s on both wheels (eqs 3-4 with w = 0)
    assert abs(moving[0].left - 0.6) < 1e-5 and abs(moving[0].right - 0.6) < 1e-5
    assert moving[0].mode == "none"


def test_the_predictive_mode_runs_in_the_arbiter_service_and_stops_without_perception(
    stack: Stack,
) -> None:
    args = ("--set", "mode=predictive", "--set", "reaction_time=0.2")
    cmds = _commands_for_a_joystick(stack, *args, samples=5)
    asked = [c for c in cmds if c.demand_left > 0]
    assert asked, "no command for the joystick's demand"
    # an assisted mode without perception commands zero, and says why
    assert all(c.mode == "predictive" and c.left == c.right == 0.0 for c in cmds)
    assert asked[0].reason == "no perception"
    ok, body = stack.params("arbiter", {"reaction_time": 0.05})
    assert not ok and "reaction_time" in body["error"]


LEASE_MS = float(  # 1000: what a session waits before it declares a silent peer gone
    json.loads(
        zenoh.Config.from_file(str(DEFAULT_ZENOH_CONFIG)).get_json("transport/link/tx/lease")
    )
)


def test_liveliness_token_vanishes_when_a_service_is_killed(stack: Stack) -> None:
    stack.start("router")
    stack.start("arbiter")
    stack.wait_alive("arbiter")
    events: queue.Queue = queue.Queue()
    stack.client().liveliness().declare_subscriber(
        stack.key("alive/arbiter"), lambda s: events.put((s.kind, time.monotonic()))
    )
    time.sleep(0.2)
    t_kill = time.monotonic()
    stack.procs["arbiter"].send_signal(signal.SIGKILL)
    kind, t_gone = events.get(timeout=5)
    while kind != messages_kind_delete():
        kind, t_gone = events.get(timeout=5)
    latency_ms = (t_gone - t_kill) * 1e3
    print(f"liveliness token gone {latency_ms:.1f} ms after SIGKILL")
    assert "arbiter" not in stack.alive()
    # the closed socket tells the router at once (2.5 ms measured); the lease (1 s,
    # transport/link/tx/lease) is the slow path this must not have taken
    assert latency_ms < LEASE_MS / 2, f"{latency_ms:.0f} ms: noticed by the lease, not the close"


def messages_kind_delete():  # noqa: ANN201
    import zenoh

    return zenoh.SampleKind.DELETE


def test_parameters_set_over_the_queryable_take_effect_and_bad_ones_are_refused(
    stack: Stack,
) -> None:
    stack.start("router")
    stack.start("arbiter")
    stack.wait_alive("arbiter")
    ok, current = stack.params("arbiter")
    assert ok and current["mode"] == "dlaff3d"
    ok, body = stack.params("arbiter", {"mode": "none"})
    assert ok and body["mode"] == "none"
    ok, body = stack.params("arbiter", {"mode": "warp-drive"})
    assert not ok and "mode" in body["error"]
    ok, body = stack.params("arbiter", {"no_such_key": 1})
    assert not ok and "no_such_key" in body["error"]
    ok, body = stack.params("arbiter", {"joystick_timeout": -1})
    assert not ok and "joystick_timeout" in body["error"]
    ok, current = stack.params("arbiter")
    assert current["mode"] == "none", "a refused set must not change anything"
    # the new mode acts: a command now carries mode none
    got: queue.Queue = queue.Queue()
    sub = stack.client().declare_subscriber(
        stack.key("arbiter/command"), lambda s: got.put(s.payload.to_bytes())
    )
    cmd = messages.decode("arbiter/command", got.get(timeout=3))
    sub.undeclare()
    assert cmd.mode == "none"


def test_params_cli_reads_sets_and_refuses(stack: Stack) -> None:
    stack.start("router")
    stack.start("arbiter")
    stack.wait_alive("arbiter")
    base = [
        sys.executable,
        "-m",
        "tools.cli",
        "params",
        "arbiter",
        "--chair-id",
        stack.chair_id,
        "--connect",
        stack.endpoint,
    ]
    r = subprocess.run(
        base + ["mode=dlaff2d"], cwd=REPO, capture_output=True, text=True, timeout=20
    )
    assert r.returncode == 0, r.stderr
    assert '"mode": "dlaff2d"' in r.stdout
    r = subprocess.run(base + ["mode=bogus"], cwd=REPO, capture_output=True, text=True, timeout=20)
    assert r.returncode == 1 and "mode" in r.stderr and "bogus" in r.stderr


def test_undecodable_payloads_are_counted_not_fatal(stack: Stack) -> None:
    stack.start("router")
    stack.start("arbiter")
    stack.wait_alive("arbiter")
    rng = np.random.default_rng(1)
    for i in range(200):
        stack.client().put(
            stack.key("joystick"),
            rng.bytes(int(rng.integers(0, 64))),
            attachment=Envelope(i + 1, 0, b"x" * 16).pack(),
        )
    stack.client().put(stack.key("joystick"), b"\x00\x01", attachment=b"short")
    time.sleep(0.5)
    replies = list(stack.client().get(stack.key("stats/arbiter"), timeout=2.0))
    import json

    body = json.loads(replies[0].ok.payload.to_bytes())
    assert body["topics"]["joystick"]["decode_errors"] == 201
    assert stack.procs["arbiter"].poll() is None


def test_sigterm_and_sigint_exit_zero_within_two_seconds(stack: Stack) -> None:
    stack.start("router")
    stack.start("arbiter", alias="a1")
    stack.start("arbiter", alias="a2")
    stack.wait_alive("router", "arbiter")
    time.sleep(0.5)
    for alias, sig in (("a1", signal.SIGTERM), ("a2", signal.SIGINT)):
        t0 = time.monotonic()
        rc = stack.stop(alias, sig, timeout=5)
        assert rc == 0, stack.log(alias)
        assert time.monotonic() - t0 < 2.0
    t0 = time.monotonic()
    assert stack.stop("router") == 0
    assert time.monotonic() - t0 < 2.0


def test_status_lists_live_services_rates_and_decode_errors(stack: Stack) -> None:
    stack.start("router")
    stack.start("arbiter")
    stack.wait_alive("router", "arbiter")
    import json

    # no pause: a service is alive only once its subscriptions are in place
    for i in range(5):
        stack.client().put(
            stack.key("joystick"), b"not cdr", attachment=Envelope(i + 1, 0, b"y" * 16).pack()
        )
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        rep = list(stack.client().get(stack.key("stats/arbiter"), timeout=1.0))
        body = json.loads(rep[0].ok.payload.to_bytes())
        if body["topics"].get("joystick", {}).get("decode_errors") == 5:
            break
        time.sleep(0.1)
    assert body["topics"].get("joystick", {}).get("decode_errors") == 5, body["topics"]
    r = forcefield(
        "status",
        "--json",
        "--window",
        "1",
        "--chair-id",
        stack.chair_id,
        "--connect",
        stack.endpoint,
        timeout=30,
    )
    assert r.returncode == 0, r.stderr
    snap = json.loads(r.stdout)
    assert {"arbiter", "router"} <= set(snap["alive"])
    assert {"arbiter", "router"} <= set(snap["stats"]), "a service's stats are missing"
    # the arbiter commands every 20 ms: about 50 Hz, and the last one is fresh
    assert 20 <= snap["topics"]["arbiter/command"]["rate_hz"] <= 80, snap["topics"]
    assert snap["topics"]["arbiter/command"]["age_ms"] < 200
    assert snap["errors"]["arbiter:joystick"]["decode_errors"] == 5, snap


def test_status_without_a_router_says_so() -> None:
    from tests.procs import free_port

    r = forcefield("status", "--connect", f"tcp/127.0.0.1:{free_port()}", timeout=30)
    assert r.returncode == 1 and "cannot reach the router" in r.stderr


def test_a_command_that_does_not_exist_says_so() -> None:
    r = forcefield("warp", timeout=30)
    assert r.returncode == 2 and "unknown command 'warp'" in r.stderr
    r = forcefield("--help", timeout=30)
    for cmd in (
        "router",
        "sim",
        "joystick",
        "perception",
        "arbiter",
        "motor",
        "bridge",
        "record",
        "replay",
        "view",
        "sensors",
        "trial",
        "evaluate",
        "sweep",
        "bench",
        "status",
        "params",
    ):
        assert f"  {cmd} " in r.stdout


def test_every_service_starts_as_python_m_and_says_who_and_where(stack: Stack) -> None:
    stack.start("router")
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.arbiter",
            "--chair-id",
            stack.chair_id,
            "--connect",
            stack.endpoint,
        ],
        cwd=REPO,
        stderr=subprocess.PIPE,
        text=True,
    )
    stack.wait_alive("arbiter")
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=10)
    assert p.returncode == 0
    assert f"arbiter starting: chair {stack.chair_id}" in err
    assert f"connect {stack.endpoint}" in err


def test_a_bad_set_is_refused_with_the_key_named(stack: Stack) -> None:
    r = forcefield("arbiter", "--set", "mode=warp", "--connect", stack.endpoint, timeout=30)
    assert r.returncode == 2 and "mode: unknown mode 'warp'" in r.stderr
    r = forcefield(
        "arbiter", "--set", "chair.layers.0.l=2.0", "--connect", stack.endpoint, timeout=30
    )
    assert r.returncode == 2 and "layers[0] (legs).l" in r.stderr


@pytest.mark.parametrize(
    "service", ["sim", "perception", "arbiter", "motor", "joystick", "record", "bridge"]
)
def test_every_service_stops_on_sigterm_with_exit_0_within_2_s(
    stack: Stack, tmp_path, service: str
) -> None:  # noqa: ANN001
    stack.start("router")
    extra = ["--out", str(tmp_path / "r.mcap")] if service == "record" else []
    if service == "sim":
        extra = ["--set", "depth_scale=0.25"]
    if service == "bridge":  # its port absent (reopened every 0.2 s), links under tmp
        extra = [f"--set=port={tmp_path / 'tty'}"]
        extra += [f"--set={k}_link={tmp_path / k}" for k in ("joystick", "motor")]
    stack.start(service, *extra)
    stack.wait_alive(service)
    time.sleep(0.5)
    t0 = time.monotonic()
    rc = stack.stop(service, signal.SIGTERM, timeout=5)
    assert rc == 0, stack.log(service)
    assert time.monotonic() - t0 < 2.0
