"""Faults on one driving stack of real processes: kills, a stall, floods, a full disk, the router.

One stack for the module (router, sim, perception, arbiter in dlaff3d, motor, joystick on a
pty, recorder), driving straight ahead at joystick speed 0.3 = 0.36 m/s. Every test leaves
it driving for the next. Figures are printed (pytest -s shows them); the assertions carry
the contract with a margin for a loaded 2-core machine, the printed figures are the
measurement.

The safety contract: the arbiter commands zero when the joystick is older than 150 ms or
the layers older than 200 ms; the motor driver follows a command only while it is fresh
(150 ms) and otherwise ramps to a stop at the chair's decel (2 m/s^2); the sim, like the
chair's controller, stops driving the wheels when motor/command is older than 150 ms.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from shared import messages
from shared.bus import BusConfig, topic_of
from shared.messages import Envelope
from tests.faults import inject
from tests.faults.harness import (
    COMMAND_TIMEOUT_S,
    DECEL,
    JOYSTICK_TIMEOUT_S,
    MOTOR_LAG_S,
    PERCEPTION_TIMEOUT_S,
    PERIOD_S,
    V_DRIVE,
    DriveStack,
    motor_stop,
    received,
    rising_after,
    rows_of,
    unsafe_arbiter_commands,
    unsafe_motor_outputs,
    wheels_stop,
)
from tests.timing import margin
from tools.common import ask_all

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

# scheduling slack on a loaded 2-core machine, on top of the contract: a figure past it is a
# TimingMargin (rerun); the safety invariants below are plain asserts (never rerun)
MARGIN_MS = 120.0


@pytest.fixture(scope="module")
def ds(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DriveStack]:
    d = DriveStack(tmp_path_factory.mktemp("faults"))
    try:
        d.up()
        d.wait_driving()
        yield d
    finally:
        d.close()


def _last(rows: list, topic: str, before_ns: int) -> int:
    """The stamp of the last sample on `topic` that arrived by `before_ns` (a stalled
    process may deliver older ones later, which nobody could act on in time)."""
    return max(r.stamp_ns for r in rows_of(rows, topic) if r.recv_ns <= before_ns)


# which input stops being valid when each service dies, and the contract for the ramp
KILLS = {
    "joystick": ("joystick", JOYSTICK_TIMEOUT_S + 2 * PERIOD_S),
    "perception": ("perception/layers", PERCEPTION_TIMEOUT_S + 2 * PERIOD_S),
    "arbiter": ("arbiter/command", COMMAND_TIMEOUT_S + PERIOD_S),
    "sim": ("perception/layers", PERCEPTION_TIMEOUT_S + 2 * PERIOD_S),
    "motor": ("motor/command", COMMAND_TIMEOUT_S + 0.01 + MOTOR_LAG_S),  # sim step + lag
}


def test_each_service_sigkilled_in_turn_the_chair_stops(ds: DriveStack) -> None:
    """(a) SIGKILL each service while driving; the output stops following within the contract."""
    figures = {}
    for victim in ("joystick", "perception", "arbiter", "sim", "motor", "record"):
        ds.wait_driving()
        t_kill = time.time_ns()
        ds.kill(victim)
        time.sleep(1.2)
        rows = ds.rows()
        if victim == "record":
            # nothing downstream depends on the recorder: still driving after 1.2 s
            recent = rows_of(rows, "motor/command", time.time_ns() - int(0.5e9))
            assert recent and all(r.state == "drive" for r in recent)
            figures[victim] = "still driving"
        else:
            topic, contract_s = KILLS[victim]
            t0 = _last(rows, topic, t_kill + int(0.05e9))
            f = wheels_stop(rows, t0) if victim == "motor" else motor_stop(rows, t0)
            figures[victim] = f
            assert f.speed == pytest.approx(V_DRIVE, abs=0.02), (victim, f)
            # safety, on the services' own stamps: from the last valid input on, the motor
            # output never rose (it held, then ramped down)
            assert not rising_after(rows, t0), (victim, rising_after(rows, t0)[:3])
            # the figures: how soon, against the contract plus a loaded machine's margin
            margin(f.ramp_ms <= contract_s * 1e3 + MARGIN_MS, (victim, f))
            # the ramp at decel: 0.36 m/s / 2 m/s^2 = 180 ms after it starts
            margin(f.zero_ms == f.zero_ms, f"{victim}: output never reached zero: {f}")
            margin(f.zero_ms <= f.ramp_ms + (V_DRIVE / DECEL) * 1e3 + MARGIN_MS + 300, (victim, f))
        assert not unsafe_motor_outputs(rows)
        assert not unsafe_arbiter_commands(rows)
        ds.restart(victim)
    print("\nSIGKILL while driving at 0.36 m/s (joystick 0.3), from the last valid input:")
    for victim, f in figures.items():
        if isinstance(f, str):
            print(f"  {victim:<10} {f}")
        else:
            what = "sim wheels" if victim == "motor" else "motor output"
            print(
                f"  {victim:<10} {what}: stops following after {f.ramp_ms:6.1f} ms,"
                f" zero after {f.zero_ms:6.1f} ms (from {f.speed:.3f} m/s)"
            )
    measured = {v: f for v, f in figures.items() if not isinstance(f, str)}
    worst_ramp = max(measured, key=lambda v: measured[v].ramp_ms)
    worst_zero = max(measured, key=lambda v: measured[v].zero_ms)
    print(
        f"  worst: stops following {measured[worst_ramp].ramp_ms:.1f} ms ({worst_ramp}),"
        f" zero {measured[worst_zero].zero_ms:.1f} ms ({worst_zero})"
    )
    ds.wait_driving()


def test_a_future_stamped_command_cannot_hold_the_sims_watchdog_open(ds: DriveStack) -> None:
    """One motor/command stamped 3 s ahead, then the motor driver dies: the wheels still
    stop on the sim's 150 ms watchdog, not 3 s later (the sim ignores and counts it)."""
    ds.wait_driving()
    motor_src = rows_of(ds.rows(), "motor/command")[-1].source
    before = ds.stats("sim")["future"]["motor/command"]
    stamp = time.time_ns() + 3_000_000_000
    ds.stack.client().put(
        ds.stack.key("motor/command"),
        messages.encode(
            "motor/command", messages.wheel_demand_msg(stamp, V_DRIVE, V_DRIVE, "drive")
        ),
        attachment=Envelope(1, stamp, os.urandom(16)).pack(),
    )
    time.sleep(0.05)
    t_kill = time.time_ns()
    ds.kill("motor")
    time.sleep(1.5)
    rows = ds.rows()
    t0 = max(
        r.stamp_ns
        for r in rows_of(rows, "motor/command")
        if r.source == motor_src and r.recv_ns <= t_kill + int(0.05e9)
    )
    f = wheels_stop(rows, t0)
    assert ds.stats("sim")["future"]["motor/command"] == before + 1  # ignored, counted
    margin(f.ramp_ms <= KILLS["motor"][1] * 1e3 + MARGIN_MS, f)
    margin(f.zero_ms <= 1500.0, f)  # it would be > 3000 ms had the sim trusted the stamp
    ds.restart("motor")
    print(
        f"\nfuture-stamped command then motor SIGKILL: wheels stop following after"
        f" {f.ramp_ms:.1f} ms, still after {f.zero_ms:.1f} ms"
    )


def test_perception_stalled_for_a_second_stops_the_chair_until_fresh_layers(
    ds: DriveStack,
) -> None:
    """(b) SIGSTOP perception 1 s: commands go to zero, and move again only on fresh layers."""
    ds.wait_driving()
    proc = ds.stack.procs["perception"]
    t_stop = time.time_ns()
    proc.send_signal(signal.SIGSTOP)
    time.sleep(1.0)
    t_cont = time.time_ns()
    proc.send_signal(signal.SIGCONT)
    ds.wait_driving(timeout=15)
    rows = ds.rows()
    t_last_layers = _last(rows, "perception/layers", t_stop + int(0.02e9))
    f = motor_stop(rows, t_last_layers)
    assert not rising_after(rows, t_last_layers, until_ns=t_cont)
    margin(f.ramp_ms <= (PERCEPTION_TIMEOUT_S + 2 * PERIOD_S) * 1e3 + MARGIN_MS, f)
    # while stopped (from the timeout on): every arbiter command is zero, for perception
    stalled = [
        c
        for c in rows_of(rows, "arbiter/command", t_last_layers + int(0.3e9))
        if c.stamp_ns < t_cont
    ]
    assert stalled and not any(c.moving for c in stalled)
    assert {c.state for c in stalled} == {"perception stale"}
    # moving again only on fresh layers: the first moving command after the stall comes
    # after the first layers that were fresh when they arrived
    fresh = [
        r
        for r in rows_of(rows, "perception/layers", t_stop)
        if r.recv_ns >= t_cont and r.recv_ns - r.stamp_ns <= PERCEPTION_TIMEOUT_S * 1e9
    ]
    moving = [c for c in rows_of(rows, "arbiter/command", t_cont) if c.moving]
    assert fresh and moving
    assert moving[0].stamp_ns >= fresh[0].stamp_ns
    stale_after = [
        r
        for r in rows_of(rows, "perception/layers", t_stop)
        if r.recv_ns >= t_cont and r.recv_ns - r.stamp_ns > PERCEPTION_TIMEOUT_S * 1e9
    ]
    assert not unsafe_arbiter_commands(rows)
    assert not unsafe_motor_outputs(rows)
    print(
        f"\nperception SIGSTOP 1 s: motor ramps {f.ramp_ms:.1f} ms after the last layers,"
        f" zero after {f.zero_ms:.1f} ms; {len(stale_after)} stale layers after SIGCONT"
        f" not acted on; moving again {(moving[0].stamp_ns - t_cont) / 1e6:.0f} ms after"
        " SIGCONT"
    )


def _capture(ds: DriveStack, seconds: float) -> dict[str, list[tuple[bytes, bytes | None]]]:
    got: dict[str, list[tuple[bytes, bytes | None]]] = {}

    def on(s: zenoh.Sample) -> None:
        t = topic_of(ds.stack.chair_id, str(s.key_expr))
        if t in messages.TOPICS and len(got.setdefault(t, [])) < 40:
            got[t].append((s.payload.to_bytes(), s.attachment.to_bytes() if s.attachment else None))

    sub = ds.stack.client().declare_subscriber(ds.stack.key("**"), on)
    time.sleep(seconds)
    sub.undeclare()
    return got


# who decodes what in this stack: (queued topics, keep-latest topics)
SUBSCRIBERS = {
    "arbiter": (("joystick", "motor/state"), ("perception/layers",)),
    "perception": (("sensors/camera_info",), ("sensors/depth", "sensors/scan", "motor/state")),
    "motor": (("arbiter/command",), ()),
    "sim": (("motor/command",), ()),
}


def test_injected_bad_samples_on_every_topic_are_counted_and_never_act(ds: DriveStack) -> None:
    """(d) corrupted, truncated, badly attached, replayed and future samples, at a high rate."""
    try:
        _inject_and_check(ds)
    finally:
        ds.observer.clear()  # the later checks look at genuine samples only, pass or fail


def _all_counted(subscribers: dict, before: dict, after: dict, n: dict) -> bool:
    """Every undecodable sample sent on a topic is counted by each subscriber (as a
    decode error, or superseded/dropped from a keep-latest inbox)."""
    for service, (queued, latest) in subscribers.items():
        for topic in queued + latest:
            b, a = before[service], after[service]
            got = sum(
                inject.stat(a, topic, k) - inject.stat(b, topic, k)
                for k in ("decode_errors", "superseded", "dropped_overflow")
            )
            if got < n.get((topic, "undecodable"), 0):
                return False
    return True


def _inject_and_check(ds: DriveStack) -> None:
    ds.wait_driving()
    genuine_sources = {r.source for r in ds.rows()}
    captured = _capture(ds, 1.0)
    items = inject.build(captured, time.time_ns(), per_kind=150, rng=np.random.default_rng(8))
    before = {s: ds.stats(s) for s in SUBSCRIBERS}
    arb_before = before["arbiter"]  # before the motor's
    # from a session of its own: the observer's session, flooding, could miss the genuine
    # samples the safety checks below need (and would see its own puts directly)
    t0 = time.time_ns()
    sent = []
    with zenoh.open(
        BusConfig(chair_id=ds.stack.chair_id, connect=(ds.stack.endpoint,)).zenoh()
    ) as session:
        for it in items:
            payload, att = it.at(time.time_ns())
            sent.append((it, att))
            session.put(
                ds.stack.key(it.topic),
                payload,
                attachment=att,
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
    t_inject = (time.time_ns() - t0) / 1e9
    n = inject.counts(items)
    # the services work through what was queued: wait (1 s, up to 6 s) until every
    # undecodable sample is counted, or until the time is up (then the check below fails)
    time.sleep(1.0)
    deadline = time.monotonic() + 5.0
    while True:
        after = {s: ds.stats(s) for s in SUBSCRIBERS}
        if time.monotonic() > deadline or _all_counted(SUBSCRIBERS, before, after, n):
            break
        time.sleep(0.25)
    arb_after = ds.stats("arbiter")  # after the motor's: it may not have counted more
    for name, p in ds.stack.procs.items():
        assert p.poll() is None, f"{name} died under injection:\n{ds.stack.log(name)}"
    ds.wait_driving(timeout=10)
    report = []
    for service, (queued, latest) in SUBSCRIBERS.items():
        b, a = before[service], after[service]
        for topic in queued + latest:

            def d(name: str, topic: str = topic, a: dict = a, b: dict = b) -> int:
                return inject.stat(a, topic, name) - inject.stat(b, topic, name)

            bad = n.get((topic, "undecodable"), 0)
            good = sum(v for (t, k), v in n.items() if t == topic and k != "undecodable")
            slack = d("superseded") + d("dropped_overflow")
            # every undecodable sample is counted as a decode error (or was never read:
            # a newer one replaced it in a keep-latest inbox); genuine ones all decode
            assert d("decode_errors") <= bad, (service, topic)
            assert d("decode_errors") + slack >= bad, (service, topic, d("decode_errors"), bad)
            rej = _rejections(service, topic, b, a)
            assert rej + slack >= good, (service, topic, rej, good)
            report.append(f"{service:<10} {topic:<20} {d('decode_errors'):5d} {rej:6d} {slack:5d}")
    # the motor never accepted an injected command: at most the arbiter's own
    accepted = after["motor"]["motor"]["accepted"] - before["motor"]["motor"]["accepted"]
    published = inject.stat(arb_after, "arbiter/command", "published") - inject.stat(
        arb_before, "arbiter/command", "published"
    )
    assert accepted <= published
    forged = {
        (it.topic, env.source.hex(), env.seq)
        for it, att in sent
        if it.decodable and (env := Envelope.unpack(it.topic, att))
    }
    rows = [
        r
        for r in ds.rows()
        if r.source in genuine_sources
        and (r.recv_ns < t0 or (r.topic, r.source, r.seq) not in forged)
    ]
    during = [r for r in rows if r.recv_ns >= t0]
    motor_out = rows_of(during, "motor/command")
    truth = rows_of(during, "sim/truth")
    assert motor_out and truth
    assert max(max(abs(r.left), abs(r.right)) for r in motor_out) <= V_DRIVE + 1e-6
    assert max(r.value for r in truth) <= V_DRIVE + 0.02
    assert not unsafe_motor_outputs(rows)
    assert not unsafe_arbiter_commands(rows)
    kinds = {k: sum(v for (_, kk), v in n.items() if kk == k) for k in {k for _, k in n}}
    print(
        f"\ninjected {len(items)} samples on {len({t for t, _ in n})} topics in {t_inject:.1f} s"
        f" ({len(items) / t_inject:.0f}/s): {kinds}"
    )
    print("service    topic                decode_err rejected unread")
    print("\n".join(report))
    print(
        f"motor accepted {accepted} of the arbiter's {published}; max motor output"
        f" {max(max(abs(r.left), abs(r.right)) for r in motor_out):.3f} m/s;"
        f" max sim speed {max(r.value for r in truth):.3f} m/s"
    )


def _rejections(service: str, topic: str, b: dict, a: dict) -> int:
    """Samples that decoded and were then refused: stale, replayed, future."""
    total = inject.rejected(a, topic) - inject.rejected(b, topic)
    fut_a, fut_b = a.get("future", {}), b.get("future", {})
    total += int(fut_a.get(topic, 0)) - int(fut_b.get(topic, 0))
    if service == "motor":  # after the per-source guard, the driver's own freshness checks
        names = ("stale", "duplicate", "out_of_order", "future", "invalid")
        total += sum(a["motor"][k] - b["motor"][k] for k in names)
    return total


GARBAGE = b"\xaa\x55\x01\x06\x00\x00garbage\xaa\x55\xff\x20J,1,2,3*FFFF\n\x00\xaaJ,\xff" * 2


def test_joystick_serial_bridge_garbage_then_unplug_then_replug(ds: DriveStack) -> None:
    """(e) garbage between the bridge's frames changes nothing; an unplug stops the chair
    (neutral after 100 ms of silence); the replugged bridge drives it again."""
    ds.wait_driving()
    ds.bridge.garbage = GARBAGE
    t_garbage = time.time_ns()
    time.sleep(1.5)
    ds.bridge.garbage = b""
    rows = ds.rows()
    joy = received(rows, "joystick", t_garbage)
    assert joy and all(r.value == pytest.approx(0.3, abs=1e-4) for r in joy)
    ds.wait_driving(timeout=5)
    t_unplug = time.time_ns()
    ds.bridge.unplug()
    time.sleep(1.0)
    src = received(ds.rows(), "joystick", t_unplug - int(0.1e9))[0].source
    rows = [r for r in ds.rows() if r.topic != "joystick" or r.source == src]
    recent = received(rows, "joystick", t_unplug - int(0.5e9))
    t0 = max(r.stamp_ns for r in recent if r.value > 0 and r.recv_ns <= t_unplug)
    f = motor_stop(rows, t0)
    neutral = received(rows, "joystick", t_unplug + int(0.3e9))
    assert neutral and all(r.value == 0.0 for r in neutral)
    assert not rising_after(rows, t0, until_ns=t_unplug + int(1e9))
    # neutral on 100 ms of silence, then at once a zero command and the ramp
    margin(f.ramp_ms <= 100 + 2 * PERIOD_S * 1e3 + MARGIN_MS, f)
    ds.bridge.plug()
    t_plug = time.time_ns()
    ds.wait_driving(timeout=15)
    resumed = min(r.recv_ns for r in rows_of(ds.rows(), "joystick", t_plug) if r.value > 0)
    margin(resumed - t_plug <= 3e9, f"joystick again {(resumed - t_plug) / 1e9:.1f} s after replug")
    assert ds.stack.procs["joystick"].poll() is None
    log = ds.stack.log("joystick")
    assert "lost" in log and "reconnected" in log
    print(
        f"\nserial unplug: motor stops following {f.ramp_ms:.1f} ms after the last frame,"
        f" zero after {f.zero_ms:.1f} ms; replugged: joystick again after"
        f" {(resumed - t_plug) / 1e6:.0f} ms"
    )


def _mount_tiny_disk(where: Path) -> Path | None:
    where.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(where)],
        capture_output=True,
        check=False,
    )
    return where if r.returncode == 0 else None


def _recorder_stats(ds: DriveStack, path: str) -> dict:
    # two recorders answer on one key: keep both
    replies = ask_all(ds.stack.client(), ds.stack.key("stats/record"), timeout=2.0)
    for r in replies:
        if r.ok is not None:
            body = json.loads(r.ok.payload.to_bytes())
            if any(path in f for f in body["recorder"]["files"]):
                return body["recorder"]
    raise AssertionError(f"no recorder writing {path}")


def test_recorder_disk_full_reports_it_and_the_stack_drives_on(ds: DriveStack) -> None:
    """(f) a second recorder on a 96 KB disk (or /dev/full): it fills, says so, keeps running."""
    ds.wait_driving()
    disk = _mount_tiny_disk(ds.tmp / "tiny")
    out = str(disk / "run.mcap") if disk else "/dev/full"
    try:
        ds.stack.start("record", "--out", out, "--set", "flush_s=0.1", alias="record-full")
        deadline = time.monotonic() + 20
        st: dict = {}
        while time.monotonic() < deadline:
            try:
                st = _recorder_stats(ds, out)
            except AssertionError:
                st = {}
            if st.get("error"):
                break
            time.sleep(0.2)
        margin(bool(st.get("error")), f"the recorder reported no error within 20 s: {st}")
        assert "No space left" in st["error"], st
        lost = st["lost"]
        main_before = _recorder_stats(ds, str(ds.tmp / "run.mcap"))["recorded"]
        ds.wait_driving(timeout=10)
        time.sleep(0.5)
        st = _recorder_stats(ds, out)
        assert st["lost"] > lost  # still counting what it cannot write
        assert ds.stack.procs["record-full"].poll() is None
        assert "recording failed" in ds.stack.log("record-full")
        assert _recorder_stats(ds, str(ds.tmp / "run.mcap"))["recorded"] > main_before
        assert not unsafe_motor_outputs(ds.rows())
        print(
            f"\ndisk full ({'96 KB tmpfs' if disk else '/dev/full'}): recorded"
            f" {st['recorded']} then '{st['error']}', {st['lost']} lost so far; the stack drives on"
        )
    finally:
        ds.stack.stop("record-full")
        ds.stack.procs.pop("record-full")
        if disk:
            subprocess.run(["umount", "-l", str(disk)], check=False)


def test_router_killed_and_restarted_services_reconnect_and_the_chair_waits(
    ds: DriveStack,
) -> None:
    """(c) SIGKILL the router for 1 s: everything stops, reconnects by itself, resumes."""
    ds.wait_driving()
    t_kill = time.time_ns()
    ds.kill("router")
    time.sleep(1.0)
    ds.start("router")
    t_restart = time.time_ns()
    ds.wait_driving(timeout=20)
    rows = ds.rows()
    truth = rows_of(rows, "sim/truth")
    before = max((r for r in truth if r.recv_ns <= t_kill), key=lambda r: r.recv_ns)
    after = min((r for r in truth if r.recv_ns >= t_restart), key=lambda r: r.recv_ns)
    resumed = min(
        r.recv_ns
        for r in rows_of(rows, "motor/command", t_restart)
        if r.state == "drive" and r.moving
    )
    outage_s = (after.recv_ns - before.recv_ns) / 1e9
    moved = after.x - before.x
    resume_s = (resumed - t_restart) / 1e9
    # stopped meanwhile: at most the 150 ms watchdog and the ramp at 0.36 m/s, not the
    # 0.36 m/s * outage it would be had the wheels kept going
    margin(moved <= V_DRIVE * (COMMAND_TIMEOUT_S + 0.3) + 0.05, (moved, outage_s))
    margin(moved < 0.5 * V_DRIVE * outage_s, (moved, outage_s))
    margin(resume_s <= 3.0 + 1.0, resume_s)  # the 3 s, with a loaded-machine margin
    assert not unsafe_motor_outputs(rows)
    assert "watchdog" in ds.stack.log("motor")
    print(
        f"\nrouter SIGKILL for 1 s: driving again {resume_s:.2f} s after the restart;"
        f" the chair moved {moved:.3f} m in the {outage_s:.2f} s without the bus"
        f" (it would have been {V_DRIVE * outage_s:.2f} m driving on)"
    )
