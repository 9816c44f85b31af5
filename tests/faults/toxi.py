"""Toxiproxy (github.com/Shopify/toxiproxy, built by .ci/run) between a service and the router.

`Toxiproxy.start()` runs toxiproxy-server on a free loopback port and talks to its HTTP
API: proxies forward a loopback port to the router's; toxics add latency and jitter, limit
bandwidth, reset connections or black-hole them. None when the binary is not built.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path

from tests.procs import REPO, free_port

BINARY_NAME = "toxiproxy-server"


def binary() -> str | None:
    built = REPO / ".cache" / "bin" / BINARY_NAME
    return str(built) if built.exists() else shutil.which(BINARY_NAME)


class Toxiproxy:
    def __init__(self, proc: subprocess.Popen, port: int) -> None:
        self.proc = proc
        self.api = f"http://127.0.0.1:{port}"

    @classmethod
    def start(cls, log: Path) -> Toxiproxy | None:
        exe = binary()
        if exe is None:
            return None
        port = free_port()
        out = open(log, "ab")  # noqa: SIM115 - closed with the process
        proc = subprocess.Popen(
            [exe, "-host", "127.0.0.1", "-port", str(port)], stdout=out, stderr=subprocess.STDOUT
        )
        tp = cls(proc, port)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                tp._call("GET", "/version")
                return tp
            except (urllib.error.URLError, ConnectionError):
                time.sleep(0.05)
        tp.close()
        raise RuntimeError("toxiproxy-server did not answer on its API")

    def _call(self, method: str, path: str, body: dict | None = None) -> object:
        data = json.dumps(body).encode() if body is not None else None
        req = urllib.request.Request(
            self.api + path, data=data, method=method, headers={"Content-Type": "application/json"}
        )
        with urllib.request.urlopen(req, timeout=5) as r:  # noqa: S310 - loopback only
            text = r.read()
        return json.loads(text) if text.strip() else None

    def proxy(self, name: str, upstream_port: int) -> int:
        """A proxy from a new loopback port to `upstream_port`; returns the new port."""
        port = free_port()
        self._call(
            "POST",
            "/proxies",
            {
                "name": name,
                "listen": f"127.0.0.1:{port}",
                "upstream": f"127.0.0.1:{upstream_port}",
                "enabled": True,
            },
        )
        return port

    def toxic(self, proxy: str, name: str, kind: str, stream: str, **attributes: float) -> None:
        self._call(
            "POST",
            f"/proxies/{proxy}/toxics",
            {
                "name": name,
                "type": kind,
                "stream": stream,
                "toxicity": 1.0,
                "attributes": attributes,
            },
        )

    def both(self, proxy: str, name: str, kind: str, **attributes: float) -> None:
        """The same toxic on both directions (service -> router and back)."""
        for stream in ("upstream", "downstream"):
            self.toxic(proxy, f"{name}-{stream}", kind, stream, **attributes)

    def clear(self, proxy: str) -> None:
        for t in self._call("GET", f"/proxies/{proxy}/toxics") or []:
            self._call("DELETE", f"/proxies/{proxy}/toxics/{t['name']}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(3)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
