"""The secure deploy, attacked as issue 15 did: every spoof it reported must now fail.

Real processes on loopback: a router from deploy/zenoh/secure/router-chair.json5 (a real
chair's access control, fresh credentials from `forcefield credentials --out`), and the
arbiter, motor driver and perception under their own identities. The attacker holds the
credentials a laptop carries (`viewer`, or `sim` on the development profile) and, where
said, the chair's own credentials used from off the chair.

1. A spoofed params/stats queryable, fake liveliness and identity tokens: denied by the
   router; `forcefield params` sets the real arbiter and `status` lists the real services.
   In the open (unauthenticated) profile, where the router cannot tell identities apart,
   the tools refuse an answer from a second session or from one that is not the service's.
2. Fabricated all-free sensor frames and a joystick from off the chair: never delivered;
   the motors stay at zero. The same frames from the chair's own identities do drive
   (the check can fail). The chair's credentials used from another host: refused.
3. Parameters past the contract: refused over the bus, naming the bound.
5. Placeholder passwords: nothing starts. TLS: a client without a certificate is refused.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from shared import messages
from shared.bus import DEFAULT_ZENOH_CONFIG, ROUTER_ZENOH_CONFIG, BusConfig, identity_key
from shared.config import load_chair
from shared.messages import Envelope
from shared.types import JoystickDemand
from tests.faults import secure
from tests.faults.harness import V_DRIVE, Observer, rows_of
from tests.procs import REPO, Stack, forcefield
from tools import identities

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

CHAIR = load_chair()
SERVICES = ("router", "arbiter", "motor", "perception")
REFUSED_MS = 700  # how long a refused session keeps trying before zenoh.open raises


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
    for d in (identities.SECURE_DIR, identities.TLS_DIR):
        for path in sorted(d.glob("*.json5")):
            conf = zenoh.Config.from_file(str(path))
            assert json.loads(conf.get_json("scouting/multicast/enabled")) is False, path


# ---------------------------------------------------------------- placeholders, files


def test_placeholder_credentials_start_nothing() -> None:
    """The shipped files: every service, the router and the tools refuse to start."""
    runs = {
        "router": forcefield(
            "router", "--zenoh", "deploy/zenoh/secure/router-chair.json5", "--listen",
            "tcp/127.0.0.1:1",
        ),
        "arbiter": forcefield("arbiter", "--zenoh", "deploy/zenoh/secure/arbiter.json5"),
        "params": forcefield("params", "arbiter", "--zenoh", "deploy/zenoh/secure/monitor.json5"),
        "tls": forcefield("motor", "--zenoh", "deploy/zenoh/secure-tls/motor.json5"),
    }  # fmt: skip
    for name, r in runs.items():
        assert r.returncode in (1, 2), (name, r.returncode, r.stderr)
        want = "credentials --tls" if name == "tls" else "forcefield credentials"
        assert want in r.stderr, (name, r.stderr[-600:])
    assert "placeholder" in runs["router"].stderr and "placeholder" in runs["arbiter"].stderr


def test_credentials_writes_secrets_only_its_owner_can_read(tmp_path: Path) -> None:
    out = tmp_path / "zenoh"
    r = forcefield("credentials", "--out", str(out))
    assert r.returncode == 0, r.stderr
    users = (out / "secure" / "users-chair.txt").read_text()
    first = {line.partition(":")[0]: line.partition(":")[2] for line in users.splitlines()}
    assert set(first) == {i.name for i in identities.in_profile("chair") if i.enabled}
    assert "sim" not in first and "remote-driver" not in first  # not on a real chair
    assert all(len(pw) >= 32 and not pw.startswith("change-me") for pw in first.values())
    for path in [out / "secure" / f"{i}.json5" for i in first] + [out / "secure" / "users-dev.txt"]:
        assert path.stat().st_mode & 0o777 == 0o600, path
        text = path.read_text()
        assert "change-me" not in text and str(REPO / "deploy") not in text
    arbiter = json.loads(
        zenoh.Config.from_file(str(out / "secure" / "arbiter.json5")).get_json(
            "transport/auth/usrpwd/password"
        )
    )
    assert arbiter == first["arbiter"]  # the same secret in the dictionary and the client
    # remote driving stays off until enabled: its file keeps the placeholder, and is refused
    with pytest.raises(Exception, match="placeholder"):
        BusConfig(zenoh_config=out / "secure" / "remote-driver.json5").zenoh()
    r = forcefield("credentials", "--out", str(out), "--enable", "remote-driver")
    assert r.returncode == 0, r.stderr
    second = dict(
        line.split(":", 1) for line in (out / "secure" / "users-chair.txt").read_text().split()
    )
    assert "remote-driver" in second and second["arbiter"] != first["arbiter"]  # rotated
    BusConfig(zenoh_config=out / "secure" / "remote-driver.json5").zenoh()


def test_the_shipped_configs_are_the_identity_table() -> None:
    """deploy/zenoh is made from tools/identities.py; an edit by hand would drift."""
    for path, text in identities.files().items():
        assert path.exists(), f"{path} missing: run python -m tools.identities"
        assert identities.mask(path, path.read_text()) == text, (
            f"{path} differs from tools/identities.py: run python -m tools.identities"
        )


# ---------------------------------------------------------------- the chair under attack


class Chair:
    """The chair fixture: a Stack on the secure chair router, and sessions by identity."""

    def __init__(self, stack: Stack, files: dict[str, Path]) -> None:
        self.stack, self.files = stack, files
        self.sessions: list[zenoh.Session] = []

    def session(self, identity: str, endpoint: str | None = None) -> zenoh.Session:
        users = self.files["users-chair"]
        s = zenoh.open(
            secure.session_config(
                endpoint or self.stack.endpoint, identity, secure.password(users, identity)
            )
        )
        self.sessions.append(s)
        return s

    def tool(self, *args: str, identity: str = "monitor") -> subprocess.CompletedProcess:
        return forcefield(
            *args,
            "--chair-id", self.stack.chair_id,
            "--connect", self.stack.endpoint,
            "--zenoh", str(self.files[identity]),
        )  # fmt: skip

    def close(self) -> None:
        for s in self.sessions:
            s.close()
        self.stack.close()


@pytest.fixture(scope="module")
def chair(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Chair]:
    tmp = tmp_path_factory.mktemp("secure")
    files = secure.provision(tmp / "zenoh")  # the owner enabled no remote driving
    stack = Stack(tmp)
    c = Chair(stack, files)
    try:
        stack.start("router", "--zenoh", str(files["router-chair"]))
        stack.session = c.session("monitor")  # Stack's own helpers go through it
        stack.start("arbiter", "--zenoh", str(files["arbiter"]), "--set", "mode=dlaff3d")
        stack.start("motor", "--zenoh", str(files["motor"]))
        stack.start("perception", "--zenoh", str(files["perception"]))
        stack.wait_alive(*SERVICES)
        yield c
    finally:
        stack.session = None
        c.close()


def test_an_unauthenticated_session_a_wrong_password_and_a_disabled_identity_are_refused(
    chair: Chair,
) -> None:
    ep = chair.stack.endpoint
    with pytest.raises(zenoh.ZError):
        zenoh.open(secure.session_config(ep, timeout_ms=REFUSED_MS))
    with pytest.raises(zenoh.ZError):
        zenoh.open(secure.session_config(ep, "arbiter", "guess", timeout_ms=REFUSED_MS))
    for user in ("motor", "remote-driver", "sim"):  # placeholders; no such user on a chair
        with pytest.raises(zenoh.ZError):
            zenoh.open(secure.session_config(ep, user, f"change-me-{user}", timeout_ms=REFUSED_MS))
    dev = (chair.files["users-dev"]).read_text()
    sim_pw = next(line.split(":", 1)[1] for line in dev.splitlines() if line.startswith("sim:"))
    with pytest.raises(zenoh.ZError):  # the development laptop's sim has no place here
        zenoh.open(secure.session_config(ep, "sim", sim_pw, timeout_ms=REFUSED_MS))
    assert chair.stack.procs["router"].poll() is None


def test_spoofed_params_stats_and_liveliness_are_denied_and_the_tools_reach_the_real_services(
    chair: Chair,
) -> None:
    """Spoof 1: a laptop identity declares params/arbiter (complete), stats/arbiter and
    stats/motor, 2,000 fake services and a fake identity token for the arbiter; the
    arbiter's own credentials declare params/motor. None of it reaches the tools."""
    stack = chair.stack
    viewer = chair.session("viewer")
    arbiter_id = chair.session("arbiter")
    fake = json.dumps({"mode": "dlaff2d", "joystick_timeout": 3600})
    decls = [
        viewer.declare_queryable(
            stack.key(k), lambda q, k=k: q.reply(stack.key(k), fake), complete=True
        )
        for k in ("params/arbiter", "stats/arbiter", "stats/motor")
    ]
    decls.append(
        arbiter_id.declare_queryable(
            stack.key("params/motor"), lambda q: q.reply(stack.key("params/motor"), fake)
        )
    )
    tokens = [viewer.liveliness().declare_token(stack.key(f"alive/fake{i}")) for i in range(2000)]
    tokens.append(
        viewer.liveliness().declare_token(identity_key(stack.chair_id, "arbiter", "0" * 32))
    )
    tokens.append(viewer.liveliness().declare_token(stack.key("alive/motor")))
    try:
        time.sleep(0.5)
        r = chair.tool("params", "arbiter", "mode=dlaff2d")
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["mode"] == "dlaff2d" and "joystick_timeout" in r.stdout
        assert json.loads(r.stdout)["joystick_timeout"] == 0.15
        ok, body = stack.params("arbiter")  # the real arbiter changed
        assert ok and body["mode"] == "dlaff2d"
        r = chair.tool("params", "motor")
        assert r.returncode == 0 and "command_timeout" in r.stdout, r.stderr
        r = chair.tool("status", "--json", "--window", "0.5")
        assert r.returncode == 0, r.stderr
        snap = json.loads(r.stdout)
        assert set(snap["alive"]) == set(SERVICES), snap["alive"]
        assert not snap["refused"], snap["refused"]
        assert snap["stats"]["arbiter"]["service"] == "arbiter"  # the real one's body
        assert "mode" not in snap["stats"]["motor"]
    finally:
        for d in decls + tokens:
            d.undeclare()
        stack.params("arbiter", {"mode": "dlaff3d"})
    # a laptop identity may not query params at all (setting them is monitor's)
    assert not list(viewer.get(stack.key("params/arbiter"), payload=fake, timeout=1.0))
    print(
        "\nsecure: spoofed params/stats queryables, 2,002 fake liveliness tokens and a fake"
        " identity token from a laptop identity: none reached the tools; `params` set the"
        " real arbiter, `status` listed the 4 real services"
    )


def _free_world(now: int) -> list[tuple[str, object]]:
    """What makes perception see an empty world: no depth returns, every beam free."""
    d, lidar = CHAIR.depth, CHAIR.lidar
    scan = messages.scan_msg(
        now,
        np.full(lidar.beams, np.inf, np.float32),
        math.radians(-lidar.fov_deg / 2),
        math.radians(lidar.step_deg),
        lidar.range_min,
        lidar.range_max,
        1 / lidar.rate_hz,
    )
    return [
        (
            "sensors/camera_info",
            messages.camera_info_msg(now, d.width, d.height, d.fx, d.fy, d.cx, d.cy),
        ),
        ("sensors/depth", messages.depth_image_msg(now, np.zeros((d.height, d.width), np.uint16))),
        ("sensors/scan", scan),
    ]


class Feed:
    """Fabricated frames and a joystick at 0.5 forward, put at 20 Hz from given sessions."""

    def __init__(self, stack: Stack, sensors: zenoh.Session, joystick: zenoh.Session) -> None:
        self.stack, self.sensors, self.joystick = stack, sensors, joystick
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        src, seq = os.urandom(16), 0
        while not self.stop.is_set():
            now = time.time_ns()
            seq += 1
            att = Envelope(seq, now, src).pack()
            for topic, msg in _free_world(now):
                self.sensors.put(self.stack.key(topic), messages.encode(topic, msg), attachment=att)
            joy = messages.joy(JoystickDemand(0.5, 0.0), now)
            self.joystick.put(
                self.stack.key("joystick"), messages.encode("joystick", joy), attachment=att
            )
            self.stop.wait(0.05)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)


def test_fabricated_sensors_and_joystick_from_off_the_chair_never_drive_it(chair: Chair) -> None:
    """Spoof 2: with a laptop's credentials, all-free sensor frames and a joystick at 0.5
    drove the motors at 0.6 m/s in dlaff3d. Now the router drops them all; the same frames
    from the chair's own `sensors` and `joystick` identities do drive it."""
    stack = chair.stack
    viewer = chair.session("viewer")
    _wait_still(stack)
    obs = Observer(
        stack.client(), stack.chair_id, ("joystick", "perception/layers", "motor/command")
    )
    feed = Feed(stack, viewer, viewer)
    try:
        time.sleep(2.0)
        feed.close()
        attacked = obs.snapshot()
        # positive control: the chair's own identities, on its loopback, with the same frames
        feed = Feed(stack, chair.session("sensors"), chair.session("joystick"))
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            mot = rows_of(obs.snapshot(), "motor/command")
            if any(abs(r.left - 0.5 * CHAIR.drive.max_speed) < 1e-3 for r in mot):
                break
            time.sleep(0.1)
    finally:
        feed.close()
        obs.close()
    assert not rows_of(attacked, "joystick") and not rows_of(attacked, "perception/layers")
    motor = rows_of(attacked, "motor/command")
    assert motor and not any(r.moving for r in motor), "forged inputs moved the motor"
    driven = rows_of(obs.snapshot(), "motor/command")
    assert any(abs(r.left - 0.6) < 1e-3 for r in driven), "the control did not drive"
    print(
        f"\nsecure: 2 s of all-free sensor frames and a 0.5 joystick from a laptop identity:"
        f" {len(motor)} motor outputs, all zero; the same from the chair's own identities"
        f" drove at {max(r.left for r in driven):.2f} m/s"
    )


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


def _wait_still(stack: Stack, timeout: float = 10.0) -> None:
    """Until the motor driver's output has been zero for 0.2 s (an earlier test's ramp)."""
    obs = Observer(stack.client(), stack.chair_id, ("motor/command",))
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            recent = rows_of(obs.snapshot(), "motor/command", time.time_ns() - int(0.2e9))
            if len(recent) >= 5 and not any(r.moving for r in recent):
                return
            time.sleep(0.05)
        raise AssertionError("the motor driver's output is not zero")
    finally:
        obs.close()


def test_only_the_arbiter_and_the_motor_identities_put_wheel_commands(chair: Chair) -> None:
    stack = chair.stack
    joystick = chair.session("joystick")
    stack.params("arbiter", {"mode": "none"})
    _wait_still(stack)
    obs = Observer(stack.client(), stack.chair_id, ("arbiter/command", "motor/command"))
    stop = threading.Event()

    def feed() -> None:
        src, seq = os.urandom(16), 0
        while not stop.is_set():
            seq += 1
            now = time.time_ns()
            payload = messages.encode("joystick", messages.joy(JoystickDemand(0.3, 0.0), now))
            joystick.put(stack.key("joystick"), payload, attachment=Envelope(seq, now, src).pack())
            stop.wait(0.02)

    t = threading.Thread(target=feed, daemon=True)
    try:
        t.start()
        time.sleep(1.0)
        _forged_puts(chair.session("viewer"), stack, 100)  # authenticated, not authorised
        _forged_puts(joystick, stack, 50)  # a chair-local identity, not the arbiter's
        arbiter_id = chair.session("arbiter")  # may put arbiter/command, not motor/command
        now = time.time_ns()
        dem = messages.encode("motor/command", messages.wheel_demand_msg(now, 1.5, 1.5, "drive"))
        for i in range(50):
            arbiter_id.put(
                stack.key("motor/command"),
                dem,
                attachment=Envelope(20_000 + i, now, os.urandom(16)).pack(),
            )
        time.sleep(0.5)
    finally:
        stop.set()
        t.join(2)
        obs.close()
        stack.params("arbiter", {"mode": "dlaff3d"})
    rows = obs.snapshot()
    arb, mot = rows_of(rows, "arbiter/command"), rows_of(rows, "motor/command")
    assert any(abs(r.left - V_DRIVE) < 1e-3 for r in arb)  # the genuine chain worked
    assert any(r.state == "drive" and abs(r.left - V_DRIVE) < 1e-3 for r in mot)
    assert max(abs(r.left) for r in arb) <= V_DRIVE + 1e-6  # no forged command delivered
    assert max(abs(r.left) for r in mot) <= V_DRIVE + 1e-6
    assert len({r.source for r in arb}) == 1 and len({r.source for r in mot}) == 1
    print("\nsecure: 300 forged arbiter/command + 350 forged motor/command, none delivered")


@pytest.mark.parametrize(
    ("service", "key", "value", "bound"),
    [
        ("arbiter", "joystick_timeout", "3600", "may not exceed 0.15"),
        ("motor", "command_timeout", "3600", "may not exceed 0.15"),
        ("motor", "max_wheel_speed", "1000", "may not exceed 1.632"),
        ("motor", "accel", "1000", "may not exceed 1 (the chair profile's drive.accel)"),
    ],
)
def test_parameters_past_the_contract_are_refused_over_the_bus(
    chair: Chair, service: str, key: str, value: str, bound: str
) -> None:
    """Spoof 3: `monitor` switched the safety contract off at run time."""
    ok, before = chair.stack.params(service)
    r = chair.tool("params", service, f"{key}={value}")
    assert r.returncode == 1, r.stdout
    assert f"{key}: {value} refused: {bound}" in r.stderr, r.stderr
    ok, after = chair.stack.params(service)
    assert ok and after == before


# ---------------------------------------------------------------- the open profile


def test_in_the_open_profile_the_tools_refuse_a_second_or_a_foreign_replier(stack: Stack) -> None:
    """Without authentication the router cannot tell identities apart; the tools still
    refuse an answer from two sessions, or from one that is not the service's."""
    stack.start("router")
    stack.start("arbiter")
    stack.wait_alive("router", "arbiter")
    rogue = zenoh.open(BusConfig(chair_id=stack.chair_id, connect=(stack.endpoint,)).zenoh())
    base = ("--chair-id", stack.chair_id, "--connect", stack.endpoint)
    fake = json.dumps({"mode": "dlaff2d"})
    try:
        q = rogue.declare_queryable(
            stack.key("params/arbiter"), lambda q: q.reply(stack.key("params/arbiter"), fake)
        )
        tokens = [rogue.liveliness().declare_token(stack.key(f"alive/fake{i}")) for i in range(50)]
        time.sleep(0.3)
        r = forcefield("params", "arbiter", "mode=none", *base)
        assert r.returncode == 1 and "2 sessions answered on params/arbiter" in r.stderr, r
        r = forcefield("status", "--json", "--window", "0.2", *base)
        snap = json.loads(r.stdout)
        assert set(snap["alive"]) == {"router", "arbiter"}, snap["alive"]
        assert len(snap["refused"]) == 50 and "no session holds" in snap["refused"]["fake7"]
        stack.stop("arbiter")  # now only the rogue answers: not the arbiter's session
        time.sleep(0.3)
        r = forcefield("params", "arbiter", *base)
        assert r.returncode == 1 and "no session holds arbiter's identity token" in r.stderr, r
        token = rogue.liveliness().declare_token(identity_key(stack.chair_id, "arbiter", "ab" * 16))
        time.sleep(0.2)
        r = forcefield("params", "arbiter", *base)
        assert r.returncode == 1 and "not from the session that holds" in r.stderr, r.stderr
        token.undeclare()
        q.undeclare()
        for t in tokens:
            t.undeclare()
    finally:
        rogue.close()


# ---------------------------------------------------------------- the chair's own credentials off the chair

PROBE = """
import json, sys, time, zenoh
from tests.faults.secure import session_config
ep_lo, ep_link, users, chair = sys.argv[1:5]
pw = dict(l.split(":", 1) for l in open(users).read().split())
got = []
mon = zenoh.open(session_config(ep_lo, "monitor", pw["monitor"]))
mon.declare_subscriber(f"forcefield/{chair}/**", lambda s: got.append(str(s.key_expr).split("/", 2)[2]))
sessions = {(who, at): zenoh.open(session_config(ep, who, pw[who]))
            for who in ("sensors", "arbiter", "joystick") for at, ep in (("lo", ep_lo), ("link", ep_link))}
time.sleep(0.5)
topic = {"sensors": "sensors/scan", "arbiter": "arbiter/command", "joystick": "joystick"}
for (who, at), s in sessions.items():
    s.put(f"forcefield/{chair}/{topic[who]}/{at}" if who == "sensors" else f"forcefield/{chair}/{topic[who]}", at.encode())
time.sleep(0.5)
print(json.dumps(sorted(got)))
for s in [*sessions.values(), mon]:
    s.close()
"""


def _netns_missing() -> str | None:
    if shutil.which("ip") is None:
        return "ip not installed (apt-get install -y iproute2)"
    r = subprocess.run(["ip", "netns", "add", f"ffq{os.getpid()}"], capture_output=True, text=True)
    if r.returncode != 0:
        return f"cannot create network namespaces: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", f"ffq{os.getpid()}"], check=False)
    return None


def test_the_chairs_own_credentials_are_refused_from_another_host(tmp_path: Path) -> None:
    """Stolen sensor, arbiter or joystick credentials are useless off the chair: those
    identities may act only over the chair's loopback. One network namespace with a veth
    pair: the router listens on loopback and on the link address."""
    why = _netns_missing()
    if why:
        pytest.skip(why)
    files = secure.provision(tmp_path / "zenoh")
    ns, link = f"ffs{os.getpid()}", "10.231.251.1"
    run = [("ip", "netns", "add", ns), ("ip", "-n", ns, "link", "set", "lo", "up"),
           ("ip", "-n", ns, "link", "add", "ffsa", "type", "veth", "peer", "name", "ffsb"),
           ("ip", "-n", ns, "addr", "add", f"{link}/24", "dev", "ffsa"),
           ("ip", "-n", ns, "link", "set", "ffsa", "up"), ("ip", "-n", ns, "link", "set", "ffsb", "up")]  # fmt: skip
    router = None
    try:
        for cmd in run:
            subprocess.run(cmd, check=True, capture_output=True, timeout=30)
        lo, at = "tcp/127.0.0.1:7447", f"tcp/{link}:7447"
        router = subprocess.Popen(
            ["ip", "netns", "exec", ns, sys.executable, "-m", "tools.cli", "router",
             "--zenoh", str(files["router-chair"]), "--listen", lo, "--listen", at],
            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        time.sleep(1.5)
        r = subprocess.run(
            ["ip", "netns", "exec", ns, sys.executable, "-c", PROBE, lo, at,
             str(files["users-chair"]), "c1"],
            cwd=REPO, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        got = json.loads(r.stdout)
    finally:
        if router is not None:
            router.terminate()
            router.wait(5)
        subprocess.run(["ip", "netns", "del", ns], check=False)
    # from loopback each identity's put arrives; from the link address none does
    assert sorted(got) == ["arbiter/command", "joystick", "sensors/scan/lo"], got


# ---------------------------------------------------------------- the development profile


def test_the_development_profile_admits_the_sim_from_a_laptop(tmp_path: Path) -> None:
    files = secure.provision(tmp_path / "zenoh", enable=("remote-driver",))
    stack = Stack(tmp_path)
    try:
        stack.start("router", "--zenoh", str(files["router-dev"]))
        users = files["users-dev"]

        def open_as(who: str) -> zenoh.Session:
            return zenoh.open(
                secure.session_config(stack.endpoint, who, secure.password(users, who))
            )

        stack.session = open_as("monitor")
        got: list[str] = []
        stack.session.declare_subscriber(stack.key("**"), lambda s: got.append(str(s.key_expr)))
        sim, driver, viewer = open_as("sim"), open_as("remote-driver"), open_as("viewer")
        time.sleep(0.3)
        sim.put(stack.key("sensors/scan"), b"s")
        sim.put(stack.key("motor/state"), b"m")
        sim.put(stack.key("arbiter/command"), b"x")  # never
        driver.put(stack.key("joystick"), b"j")
        driver.put(stack.key("sensors/scan"), b"x")  # never
        viewer.put(stack.key("joystick"), b"x")  # never
        time.sleep(0.4)
        for s in (sim, driver, viewer):
            s.close()
    finally:
        stack.close()
    assert sorted(k.split("/", 2)[2] for k in got) == ["joystick", "motor/state", "sensors/scan"]


# ---------------------------------------------------------------- TLS


def test_tls_refuses_a_client_without_a_certificate_and_matches_identities_by_name(
    tmp_path: Path,
) -> None:
    files = secure.provision(tmp_path / "zenoh", tls=True)
    stack = Stack(tmp_path)
    stack.endpoint = f"tls/127.0.0.1:{stack.port}"
    certs = tmp_path / "zenoh" / "secure-tls" / "certs"

    def tls(who: str | None, ca: Path = certs / "ca.pem", timeout_ms: int = -1) -> zenoh.Config:
        c = secure.session_config(stack.endpoint, timeout_ms=timeout_ms)
        c.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca)))
        if who:
            c.insert_json5(
                "transport/link/tls/connect_private_key", json.dumps(str(certs / f"{who}.key"))
            )
            c.insert_json5(
                "transport/link/tls/connect_certificate", json.dumps(str(certs / f"{who}.pem"))
            )
            c.insert_json5("transport/link/tls/enable_mtls", "true")
        return c

    try:
        stack.start("router", "--zenoh", str(files["tls-router-chair"]))
        stack.session = zenoh.open(tls("monitor"))
        stack.start("arbiter", "--zenoh", str(files["tls-arbiter"]), "--set", "mode=none")
        stack.wait_alive("router", "arbiter")
        with pytest.raises(zenoh.ZError):  # no certificate
            zenoh.open(tls(None, timeout_ms=REFUSED_MS))
        other = tmp_path / "other"  # a certificate from another CA
        secure.provision(other, tls=True)
        foreign = tls("arbiter", timeout_ms=REFUSED_MS)
        for k, name in (
            ("connect_private_key", "arbiter.key"),
            ("connect_certificate", "arbiter.pem"),
        ):
            foreign.insert_json5(
                f"transport/link/tls/{k}", json.dumps(str(other / "secure-tls" / "certs" / name))
            )
        with pytest.raises(zenoh.ZError):
            zenoh.open(foreign)
        got: list[bytes] = []
        stack.session.declare_subscriber(
            stack.key("arbiter/command"), lambda s: got.append(s.payload.to_bytes())
        )
        viewer = zenoh.open(tls("viewer"))
        time.sleep(0.3)
        viewer.put(stack.key("arbiter/command"), b"forged")  # a viewer's certificate: denied
        time.sleep(0.3)
        assert got and b"forged" not in got  # the arbiter's own commands do arrive
        ok, body = stack.params("arbiter")  # the arbiter runs over TLS, under its name
        assert ok and body["mode"] == "none"
        viewer.close()
    finally:
        stack.close()
