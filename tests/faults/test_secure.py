"""The two-host deploy's security: user/password authentication and access control.

A router from deploy/zenoh/secure/router.json5 (fresh passwords, `secure.provision`),
the arbiter and the motor driver under their own identities. An unauthenticated session
and a wrong password are refused; an authenticated identity other than the arbiter's or
the motor's puts fast wheel commands that never reach the motor driver (nor anyone).
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from shared import messages
from shared.bus import DEFAULT_ZENOH_CONFIG, ROUTER_ZENOH_CONFIG, BusConfig
from shared.messages import Envelope
from shared.types import JoystickDemand
from tests.faults import secure
from tests.faults.harness import V_DRIVE, Observer, rows_of
from tests.procs import Stack

pytestmark = [pytest.mark.slow]


def test_the_default_profile_is_loopback_only_with_multicast_off() -> None:
    for path in (DEFAULT_ZENOH_CONFIG, ROUTER_ZENOH_CONFIG):
        conf = zenoh.Config.from_file(str(path))
        mode = json.loads(conf.get_json("mode"))
        for what in ("listen", "connect") if mode == "router" else ("connect",):
            eps = json.loads(conf.get_json(f"{what}/endpoints") or "[]")
            eps = eps if isinstance(eps, list) else eps.get(mode, [])  # per-mode defaults
            assert all(e.startswith(("tcp/127.0.0.1:", "tcp/[::1]:")) for e in eps), (path, eps)
        assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
        assert json.loads(conf.get_json("scouting/gossip/enabled")) is False
    # whatever a config file says, a service's session never scouts by multicast
    assert json.loads(BusConfig().zenoh().get_json("scouting/multicast/enabled")) is False
    for path in sorted(secure.SECURE_DIR.glob("*.json5")):
        conf = zenoh.Config.from_file(str(path))
        assert json.loads(conf.get_json("scouting/multicast/enabled")) is False, path


@pytest.fixture
def secured(tmp_path: Path) -> Iterator[tuple[Stack, dict[str, Path]]]:
    files = secure.provision(tmp_path / "secure")
    stack = Stack(tmp_path)
    sessions: list[zenoh.Session] = []
    try:
        stack.start("router", "--zenoh", str(files["router"]))
        monitor = zenoh.open(
            secure.session_config(
                stack.endpoint, "monitor", secure.password(files["users"], "monitor")
            )
        )
        sessions.append(monitor)
        stack.session = monitor  # Stack's own helpers (wait_alive, params) go through it
        stack.start("arbiter", "--zenoh", str(files["arbiter"]), "--set", "mode=none")
        stack.start("motor", "--zenoh", str(files["motor"]))
        stack.wait_alive("router", "arbiter", "motor")
        yield stack, files
    finally:
        stack.close()


def test_an_unauthenticated_session_and_a_wrong_password_are_refused(secured) -> None:  # noqa: ANN001
    stack, files = secured
    with pytest.raises(zenoh.ZError):
        zenoh.open(secure.session_config(stack.endpoint, timeout_ms=1500))
    with pytest.raises(zenoh.ZError):
        zenoh.open(secure.session_config(stack.endpoint, "arbiter", "guess", timeout_ms=1500))
    # the shipped placeholder password is not the provisioned one
    with pytest.raises(zenoh.ZError):
        zenoh.open(
            secure.session_config(stack.endpoint, "motor", "change-me-motor", timeout_ms=1500)
        )
    assert stack.procs["router"].poll() is None


def _joystick_feed(session: zenoh.Session, key: str, stop: threading.Event) -> None:
    src = os.urandom(16)
    seq = 0
    while not stop.is_set():
        seq += 1
        now = time.time_ns()
        payload = messages.encode("joystick", messages.joy(JoystickDemand(0.3, 0.0), now))
        session.put(key, payload, attachment=Envelope(seq, now, src).pack())
        stop.wait(0.02)


def _forged_puts(session: zenoh.Session, stack: Stack, n: int) -> None:
    src = os.urandom(16)
    full = JoystickDemand(1.0, 0.0)
    for i in range(n):
        now = time.time_ns()
        att = Envelope(10_000 + i, now, src).pack()
        cmd = messages.wheel_command_msg(now, "none", full, 1.5, 1.5, 1.5, 1.5, (0, 0, 0, 0), "")
        session.put(
            stack.key("arbiter/command"), messages.encode("arbiter/command", cmd), attachment=att
        )
        dem = messages.wheel_demand_msg(now, 1.5, 1.5, "drive")
        session.put(
            stack.key("motor/command"), messages.encode("motor/command", dem), attachment=att
        )
        time.sleep(0.005)


def _stats(stack: Stack, service: str) -> dict:
    replies = list(stack.client().get(stack.key(f"stats/{service}"), timeout=2))
    assert replies and replies[0].ok is not None
    return json.loads(replies[0].ok.payload.to_bytes())


def test_only_the_arbiter_and_the_motor_identities_put_wheel_commands(secured) -> None:  # noqa: ANN001
    stack, files = secured
    users = files["users"]
    laptop = zenoh.open(
        secure.session_config(stack.endpoint, "laptop", secure.password(users, "laptop"))
    )
    arbiter_id = zenoh.open(
        secure.session_config(stack.endpoint, "arbiter", secure.password(users, "arbiter"))
    )
    obs = Observer(stack.client(), stack.chair_id, ("arbiter/command", "motor/command"))
    stop = threading.Event()
    feed = threading.Thread(
        target=_joystick_feed, args=(laptop, stack.key("joystick"), stop), daemon=True
    )
    try:
        feed.start()  # the laptop may put the joystick: the arbiter drives at 0.36 m/s
        time.sleep(1.0)
        arb_before, before = _stats(stack, "arbiter"), _stats(stack, "motor")
        _forged_puts(laptop, stack, 100)  # authenticated, not authorised
        # the arbiter's identity may put arbiter/command but not motor/command
        now = time.time_ns()
        dem = messages.wheel_demand_msg(now, 1.5, 1.5, "drive")
        for i in range(50):
            arbiter_id.put(
                stack.key("motor/command"),
                messages.encode("motor/command", dem),
                attachment=Envelope(20_000 + i, now, os.urandom(16)).pack(),
            )
        time.sleep(0.5)
        after, arb_after = _stats(stack, "motor"), _stats(stack, "arbiter")
        # a denied parameter change: only `monitor` may query params
        replies = list(
            laptop.get(
                stack.key("params/arbiter"), payload=json.dumps({"mode": "dlaff3d"}), timeout=1
            )
        )
    finally:
        stop.set()
        feed.join(2)
        obs.close()
        laptop.close()
        arbiter_id.close()
    rows = obs.snapshot()
    arb = rows_of(rows, "arbiter/command")
    mot = rows_of(rows, "motor/command")
    # the genuine chain worked: the arbiter's commands reached the motor, which drove
    assert any(abs(r.left - V_DRIVE) < 1e-3 for r in arb)
    assert any(r.state == "drive" and abs(r.left - V_DRIVE) < 1e-3 for r in mot)
    # no forged command was delivered to anyone, and the motor never went faster
    assert max(abs(r.left) for r in arb) <= V_DRIVE + 1e-6
    assert max(abs(r.left) for r in mot) <= V_DRIVE + 1e-6
    assert len({r.source for r in arb}) == 1 and len({r.source for r in mot}) == 1
    received = (
        after["topics"]["arbiter/command"]["received"]
        - before["topics"]["arbiter/command"]["received"]
    )
    published = (
        arb_after["topics"]["arbiter/command"]["published"]
        - arb_before["topics"]["arbiter/command"]["published"]
    )
    accepted = after["motor"]["accepted"] - before["motor"]["accepted"]
    # what reached the motor driver is at most what the arbiter sent: no forged command
    assert 0 < accepted <= received <= published
    assert not replies
    ok, body = stack.params("arbiter")
    assert ok and body["mode"] == "none"
    print(
        f"\nsecure: 100 forged arbiter/command + 150 forged motor/command from authenticated"
        f" identities, none delivered; the motor received {received} commands, the arbiter"
        f" sent {published}"
    )
