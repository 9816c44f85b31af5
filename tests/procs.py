"""Fixtures for tests that start real processes with real Zenoh sessions on loopback."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from shared.bus import BusConfig, key
from tests.timing import margin
from tools.common import terminate

REPO = Path(__file__).resolve().parent.parent


def forcefield(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
    """Run `forcefield <args>` (as `python -m tools.cli`) in the checkout; output captured."""
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Stack:
    """Processes of one test, all on one router port and one chair id; all killed at the end."""

    def __init__(self, tmp: Path) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.chair_id = f"t{os.getpid()}x{self.port}"
        self.tmp = tmp
        self.procs: dict[str, subprocess.Popen] = {}
        self.session: zenoh.Session | None = None

    def start(self, name: str, *args: str, alias: str | None = None) -> subprocess.Popen:
        alias = alias or name
        common = ["--chair-id", self.chair_id]
        if name == "router":
            common += ["--listen", self.endpoint]
        else:
            common += ["--connect", self.endpoint]
        log = open(self.tmp / f"{alias}.log", "ab")  # noqa: SIM115 - closed with the process
        proc = subprocess.Popen(
            [sys.executable, "-m", "tools.cli", name, *common, *args],
            cwd=REPO,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.procs[alias] = proc
        return proc

    def log(self, alias: str) -> str:
        return (self.tmp / f"{alias}.log").read_text(errors="replace")

    def client(self) -> zenoh.Session:
        if self.session is None:
            self.session = zenoh.open(
                BusConfig(chair_id=self.chair_id, connect=(self.endpoint,)).zenoh()
            )
        return self.session

    def key(self, topic: str) -> str:
        return key(self.chair_id, topic)

    def alive(self) -> set[str]:
        return {
            str(r.ok.key_expr).rsplit("/", 1)[-1]
            for r in self.client().liveliness().get(self.key("alive/*"), timeout=1.0)
            if r.ok is not None
        }

    def wait_alive(self, *names: str, timeout: float = 15.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if set(names) <= self.alive():
                return
            for n, p in self.procs.items():
                if p.poll() is not None:
                    raise AssertionError(f"{n} exited with {p.returncode}:\n{self.log(n)}")
            time.sleep(0.05)
        margin(False, f"not alive after {timeout} s: {set(names) - self.alive()}")

    def params(self, service: str, changes: dict | None = None) -> tuple[bool, dict]:
        payload = json.dumps(changes) if changes else None
        replies = list(
            self.client().get(self.key(f"params/{service}"), payload=payload, timeout=2.0)
        )
        assert replies, f"no reply from {service}"
        r = replies[0]
        if r.ok is not None:
            return True, json.loads(r.ok.payload.to_bytes())
        return False, json.loads(r.err.payload.to_bytes())

    def stop(self, alias: str, sig: int = signal.SIGTERM, timeout: float = 5.0) -> int:
        p = self.procs[alias]
        if p.poll() is None:
            p.send_signal(sig)
        return p.wait(timeout)

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None
        terminate(self.procs.values())


class UpRun:
    """`forcefield up <args>` in the background, its stderr lines collected as they come."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tools.cli", "up", *args],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(
            target=lambda: self.lines.extend(iter(self.proc.stderr.readline, "")), daemon=True
        )
        self._reader.start()

    @property
    def text(self) -> str:
        return "".join(self.lines)

    def wait_for(self, needle: str, timeout: float = 60.0) -> str:
        """The first stderr line holding `needle`; fails if up ends or time runs out."""
        end = time.monotonic() + timeout
        while True:
            for line in list(self.lines):
                if needle in line:
                    return line
            assert self.proc.poll() is None, f"up ended ({self.proc.returncode}):\n{self.text}"
            margin(time.monotonic() < end, f"no {needle!r} within {timeout} s:\n{self.text}")
            time.sleep(0.1)

    def stop(self, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout)
        finally:
            self._reader.join(5)
