"""The stack split across two hosts: two network namespaces joined by a veth pair.

Chair side (namespace C): the secure router, perception, arbiter, motor. Laptop side
(namespace L): the sim and the joystick (on a pty, speed 0.3), clients of the chair's
router through Toxiproxy (in L), which adds the link's latency. Both halves are started from deploy/stacks/two-host-{chair,laptop}.yaml
with the credentials of deploy/zenoh/secure provisioned afresh. Packet loss comes from
nftables (`numgen random mod 10 0 drop`: this kernel has no netem). Only addresses in
10.231.x.0/24, inside those namespaces, and each namespace's own loopback are used.

Measured: under 50 ms latency each way and 10% loss the chair stays safe (no command
older than the contract acts) and how much of the time it still drives; a partition stops
the wheels (the sim's watchdog, on the laptop) and the motor output (on the chair); after
healing, how long until the stack drives again.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.faults import secure
from tests.faults.harness import (
    COMMAND_TIMEOUT_S,
    DECEL,
    JOYSTICK_TIMEOUT_S,
    MOTOR_LAG_S,
    PERIOD_S,
    V_DRIVE,
    PtyBridge,
    load_rows,
    motor_stop,
    received,
    rising_after,
    rows_of,
    unsafe_arbiter_commands,
    unsafe_motor_outputs,
)
from tests.faults.toxi import binary as toxiproxy_binary
from tests.procs import REPO
from tests.timing import margin
from tools.common import terminate
from tools.up import load_stack

# Timing across two namespaces on a shared 2-core machine: a figure (a TimingMargin) can
# miss its margin when the machine stalls and gets two more tries (tests/faults/conftest.py);
# the safety checks (unsafe_*, on the services' own stamps) fail the first time.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

PORT = 7447
N = os.getpid() % 200 + 20
NET = f"10.231.{N}"
CHAIR_IP, LAPTOP_IP = f"{NET}.1", f"{NET}.2"
MIN_DRIVING_SHARE = 0.25  # of the 8 s under 50 ms each way and 10 % loss


def _run(*cmd: str, check: bool = True, stdin: str | None = None) -> subprocess.CompletedProcess:
    # bounded: a tool that hangs fails the test with its command line instead of the suite
    return subprocess.run(cmd, capture_output=True, text=True, check=check, input=stdin, timeout=60)


def _why_not() -> str | None:
    """The reason this machine cannot run the test, or None."""
    for tool in ("ip", "nft"):
        if shutil.which(tool) is None:
            return f"{tool} not installed (apt-get install -y iproute2 nftables)"
    if toxiproxy_binary() is None:
        return "toxiproxy-server not built (.ci/run builds it into .cache/bin)"
    probe = f"ffprobe{os.getpid()}"
    r = _run("ip", "netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"cannot create network namespaces: {r.stderr.strip() or r.returncode}"
    _run("ip", "netns", "del", probe, check=False)
    return None


class TwoHosts:
    """The namespaces, the link, and the processes in them; all removed on close()."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.chair_ns, self.laptop_ns = f"ffc{N}x{os.getpid()}", f"ffl{N}x{os.getpid()}"
        self.chair_if, self.laptop_if = f"ffc{N}", f"ffl{N}"
        self.procs: dict[str, subprocess.Popen] = {}
        self.chair_id = f"n{os.getpid()}"
        self.files = secure.provision(tmp / "zenoh", enable=("remote-driver",))

    # ------------------------------------------------------------- the network
    def make(self) -> None:
        c, lp = self.chair_ns, self.laptop_ns
        _run("ip", "netns", "add", c)
        _run("ip", "netns", "add", lp)
        _run(
            "ip", "link", "add", self.chair_if, "netns", c, "type", "veth",
            "peer", "name", self.laptop_if, "netns", lp,
        )  # fmt: skip
        for ns, dev, ip in ((c, self.chair_if, CHAIR_IP), (lp, self.laptop_if, LAPTOP_IP)):
            _run("ip", "-n", ns, "addr", "add", f"{ip}/24", "dev", dev)
            _run("ip", "-n", ns, "link", "set", dev, "up")
            _run("ip", "-n", ns, "link", "set", "lo", "up")

    def nft(self, rules: str) -> None:
        """Replace the chair side's filter table with `rules` (chain bodies on its veth)."""
        _run(
            "ip",
            "netns",
            "exec",
            self.chair_ns,
            "nft",
            "delete",
            "table",
            "inet",
            "ff",
            check=False,
        )
        if rules:
            script = (
                "table inet ff {\n"
                f"  chain in {{ type filter hook input priority 0; policy accept;\n"
                f'    iifname "{self.chair_if}" {rules};\n  }}\n'
                f"  chain out {{ type filter hook output priority 0; policy accept;\n"
                f'    oifname "{self.chair_if}" {rules};\n  }}\n'
                "}\n"
            )
            _run("ip", "netns", "exec", self.chair_ns, "nft", "-f", "-", stdin=script)

    def loss(self, every: int) -> None:
        self.nft(f"numgen random mod {every} 0 drop")

    def partition(self) -> None:
        self.nft("drop")

    def heal(self) -> None:
        self.nft("")

    # ------------------------------------------------------------- processes
    def spawn(self, alias: str, ns: str, cmd: list[str]) -> None:
        log = open(self.tmp / f"{alias}.log", "ab")  # noqa: SIM115 - closed with the process
        # Toxiproxy logs every link event at its default level: that costs CPU the test needs
        env = {**os.environ, "LOG_LEVEL": "warn"}
        self.procs[alias] = subprocess.Popen(
            ["ip", "netns", "exec", ns, *cmd],
            cwd=REPO,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env=env,
        )

    def service(self, alias: str, ns: str, name: str, args: list[str]) -> None:
        common = ["--chair-id", self.chair_id]
        self.spawn(alias, ns, [sys.executable, "-m", "tools.cli", name, *common, *args])

    def log(self, alias: str) -> str:
        return (self.tmp / f"{alias}.log").read_text(errors="replace")

    def secure_args(self, args: tuple[str, ...]) -> list[str]:
        """The profile's args with the shipped secure configs swapped for provisioned ones."""
        out = []
        for a in args:
            p = Path(a)
            if a.startswith("deploy/zenoh/secure/") and p.stem in self.files:
                a = str(self.files[p.stem])
            out.append(a)
        return out

    def close(self) -> None:
        terminate(self.procs.values())
        for ns in (self.chair_ns, self.laptop_ns):
            _run("ip", "netns", "del", ns, check=False)


def _toxiproxy(hosts: TwoHosts, api_port: int, listen_port: int) -> None:
    """Toxiproxy in the laptop's namespace: laptop loopback -> chair router, 50 ms each way."""
    config = hosts.tmp / "toxiproxy.json"
    config.write_text(
        json.dumps(
            [
                {
                    "name": "link",
                    "listen": f"127.0.0.1:{listen_port}",
                    "upstream": f"{CHAIR_IP}:{PORT}",
                    "enabled": True,
                }
            ]
        )
    )
    hosts.spawn(
        "toxiproxy",
        hosts.laptop_ns,
        [toxiproxy_binary(), "-host", "127.0.0.1", "-port", str(api_port), "-config", str(config)],
    )


def _toxic(hosts: TwoHosts, api_port: int, method: str, path: str, body: dict | None) -> None:
    """Call the API inside the laptop's namespace (its loopback is not ours)."""
    code = (
        "import json,sys,time,urllib.request as u\n"
        "body=sys.stdin.read().encode() or None\n"
        "for i in range(40):\n"
        "  try:\n"
        f"    r=u.Request('http://127.0.0.1:{api_port}{path}',data=body,"
        f"method='{method}',headers={{'Content-Type':'application/json'}}); u.urlopen(r,timeout=5); break\n"
        "  except OSError: time.sleep(0.05)\n"
    )
    r = _run(
        "ip", "netns", "exec", hosts.laptop_ns, sys.executable, "-c", code,
        stdin=json.dumps(body) if body else "",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr


@pytest.fixture(scope="module")
def hosts(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TwoHosts]:
    why = _why_not()
    if why:
        pytest.skip(why)
    tmp = tmp_path_factory.mktemp("netns")
    h = TwoHosts(tmp)
    bridge = PtyBridge(tmp / "ttyJOY")
    try:
        h.make()
        from tests.faults.harness import open_floor

        values = {
            "scenario": str(open_floor(tmp)),
            "driver": f"serial:{bridge.path}",
            "assist": "dlaff3d",
            "record": "",
            "view": "",
            "file": "",
            "chair_id": h.chair_id,
            "interactive": "false",
        }
        chair = load_stack(str(REPO / "deploy/stacks/two-host-chair.yaml"), values)
        laptop = load_stack(str(REPO / "deploy/stacks/two-host-laptop.yaml"), values)
        local = f"tcp/127.0.0.1:{PORT}"
        for spec in chair:
            args = h.secure_args(spec.args)
            if spec.name == "router":
                args += ["--listen", f"tcp/{CHAIR_IP}:{PORT}", "--listen", local]
            else:
                args += ["--connect", local]
            h.service(f"chair-{spec.name}", h.chair_ns, spec.name, args)
        api, proxied = 18474, 17448
        _toxiproxy(h, api, proxied)
        for spec in laptop:
            args = h.secure_args(spec.args) + ["--connect", f"tcp/127.0.0.1:{proxied}"]
            if spec.name == "sim":
                args += ["--set", "depth_scale=0.25", "--set", "noise=false"]
            h.service(f"laptop-{spec.name}", h.laptop_ns, spec.name, args)
        users = h.files["users-dev"]
        # --password=...: a generated password may begin with "-" (token_urlsafe)
        h.spawn(
            "chair-observer",
            h.chair_ns,
            [
                sys.executable, "-m", "tests.faults.observe", "--connect", local,
                "--chair-id", h.chair_id, "--out", str(tmp / "chair.jsonl"),
                "--user", "monitor", f"--password={secure.password(users, 'monitor')}",
            ],
        )  # fmt: skip
        h.spawn(  # what the sim sees: through the same proxy, across the same link
            "laptop-observer",
            h.laptop_ns,
            [
                sys.executable, "-m", "tests.faults.observe",
                "--connect", f"tcp/127.0.0.1:{proxied}",
                "--chair-id", h.chair_id, "--out", str(tmp / "laptop.jsonl"),
                "--user", "viewer", f"--password={secure.password(users, 'viewer')}",
            ],
        )  # fmt: skip
        h.api = api  # type: ignore[attr-defined]
        wait_driving(h, timeout=60)
        yield h
    finally:
        h.close()
        bridge.close()


def rows(h: TwoHosts, side: str) -> list:
    return load_rows(h.tmp / f"{side}.jsonl")


def wait_driving(h: TwoHosts, timeout: float = 30.0) -> float:
    """Seconds until the chair's motor follows 0.36 m/s and the laptop's sim moves."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        now = time.time_ns()
        mot = received(rows(h, "chair"), "motor/command", now - int(0.5e9))
        truth = received(rows(h, "laptop"), "sim/truth", now - int(0.3e9))
        if (
            len(mot) >= 15
            and all(m.state == "drive" and abs(m.left - V_DRIVE) < 1e-3 for m in mot)
            and truth
            and truth[-1].value > 0.3
        ):
            return time.monotonic() - t0
        for n, p in h.procs.items():
            if p.poll() is not None:
                raise AssertionError(f"{n} exited with {p.returncode}:\n{h.log(n)}")
        time.sleep(0.1)
    logs = "\n".join(f"--- {n}\n{h.log(n)[-1500:]}" for n in h.procs)
    margin(False, f"the two hosts are not driving after {timeout} s\n{logs}")
    return timeout


def test_latency_and_loss_between_the_hosts_keep_the_chair_safe(hosts: TwoHosts) -> None:
    h = hosts
    api = h.api  # type: ignore[attr-defined]
    wait_driving(h)
    for stream in ("upstream", "downstream"):
        _toxic(
            h, api, "POST", "/proxies/link/toxics",
            {"name": f"lat-{stream}", "type": "latency", "stream": stream,
             "attributes": {"latency": 50, "jitter": 5}},
        )  # fmt: skip
    h.loss(10)
    t = time.time_ns()
    try:
        time.sleep(8.0)
    finally:
        h.heal()
        for stream in ("upstream", "downstream"):
            _toxic(h, api, "DELETE", f"/proxies/link/toxics/lat-{stream}", None)
    chair, laptop = rows(h, "chair"), rows(h, "laptop")
    window = [r for r in chair if r.recv_ns >= t]
    assert not unsafe_arbiter_commands(chair)  # no command on a joystick older than 150 ms
    assert not unsafe_motor_outputs(chair)  # the motor never followed a stale command
    joy_age = sorted(
        (r.recv_ns - r.stamp_ns) / 1e6 for r in window if r.topic == "joystick"
    )  # the joystick crossed the link: its age at the chair
    mot = received(laptop, "motor/command", t)  # the motor's demands at the laptop's sim
    mot_age = sorted((r.recv_ns - r.stamp_ns) / 1e6 for r in mot)
    too_old = sum(a > COMMAND_TIMEOUT_S * 1e3 for a in mot_age)
    driving = received(chair, "motor/command", t)
    share = sum(m.state == "drive" and abs(m.left - V_DRIVE) < 1e-3 for m in driving) / max(
        1, len(driving)
    )
    stale = [c for c in received(chair, "arbiter/command", t) if c.state == "joystick stale"]
    assert joy_age and mot_age
    assert joy_age[len(joy_age) // 2] >= 45  # the latency is really there
    # availability, not safety: late samples stop the chair for a moment and it drives on
    # (55-100 % measured); a link this bad must not leave it stopped
    margin(share >= MIN_DRIVING_SHARE, f"driving only {share:.0%} of the time")
    wait_driving(h)
    print(
        f"\ntwo hosts, 50+-5 ms each way and 10% loss each way for 8 s: joystick age at the"
        f" chair median {joy_age[len(joy_age) // 2]:.0f} ms, worst {joy_age[-1]:.0f} ms;"
        f" motor demands at the sim median {mot_age[len(mot_age) // 2]:.0f} ms, worst"
        f" {mot_age[-1]:.0f} ms ({too_old} of {len(mot_age)} older than 150 ms: the sim's"
        f" watchdog ignores those); {len(stale)} zero commands for a stale joystick; the"
        f" motor output was at the full 0.36 m/s {share:.0%} of the time; no command older"
        " than the contract acted"
    )


def test_a_partition_stops_the_chair_and_healing_resumes_it(hosts: TwoHosts) -> None:
    h = hosts
    wait_driving(h)
    t_cut = time.time_ns()
    h.partition()
    time.sleep(2.0)
    h.heal()
    back_s = wait_driving(h, timeout=40)
    chair, laptop = rows(h, "chair"), rows(h, "laptop")
    # chair side: the last joystick sample that crossed, then the arbiter's zero, the ramp
    t_joy = max(r.stamp_ns for r in rows_of(chair, "joystick") if r.recv_ns <= t_cut)
    mf = motor_stop(chair, t_joy)
    assert not rising_after(chair, t_joy, t_cut + int(2e9))
    margin(mf.ramp_ms <= (JOYSTICK_TIMEOUT_S + 2 * PERIOD_S) * 1e3 + 120, mf)
    # laptop side: the sim's own watchdog. Its samples cross the cut link too, so the proof
    # is where the chair stood: from the last pose before the cut to the first after it
    # healed, the distance is that of the watchdog's 150 ms and the ramp, not of 2 s driving
    truth = rows_of(laptop, "sim/truth")
    before = max((r for r in truth if r.recv_ns <= t_cut), key=lambda r: r.stamp_ns)
    after = min((r for r in truth if r.recv_ns >= t_cut + int(2e9)), key=lambda r: r.stamp_ns)
    moved = after.x - before.x
    ramp_m = V_DRIVE**2 / (2 * DECEL) + V_DRIVE * MOTOR_LAG_S  # decel ramp + motor lag
    # the time the wheels kept going at full speed after the last pose before the cut
    full_ms = max(0.0, moved - ramp_m) / V_DRIVE * 1e3 - (t_cut - before.stamp_ns) / 1e6
    margin(moved <= V_DRIVE * (COMMAND_TIMEOUT_S + 0.05 + 0.15) + ramp_m, moved)
    margin(moved < 0.25 * V_DRIVE * 2.0, moved)
    from_cut_motor = (t_joy - t_cut) / 1e6 + mf.ramp_ms
    assert not unsafe_motor_outputs(chair)
    print(
        f"\npartition: the motor stops following {mf.ramp_ms:.0f} ms after the last joystick"
        f" sample ({from_cut_motor:.0f} ms after the cut), output zero after"
        f" {mf.zero_ms:.0f} ms; the sim's wheels moved {moved:.3f} m in the 2 s partition"
        f" (driving on: {V_DRIVE * 2:.2f} m): full speed for ~{full_ms:.0f} ms after the cut,"
        f" then the ramp; healed: driving again {back_s:.1f} s after healing"
    )
