"""`VIEW=web`: Rerun's own web viewer, served to a browser (a clinician's tablet).

The Python SDK's `serve_grpc` and `serve_web_viewer` bind every interface (0.0.0.0) and
take no address; the `rerun` command's `--serve-web --bind` does, so the view service
runs it as a child: a gRPC proxy the recording streams to and the web viewer's HTTP
server, both on `host` (loopback unless told otherwise). The page's `url=` names the
proxy, so a browser that opens the address sees the stack at once.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
import urllib.parse
from pathlib import Path

from shared.processes import dies_with_parent

DEFAULT_HOST = "127.0.0.1"
DEFAULT_WEB_PORT = 9090
START_S = 15.0
FREE_WAIT_S = 3.0


def parse_web(spec: str | None) -> tuple[str, int]:
    """`--web`, `--web=PORT`, `--web=HOST:PORT` -> (host, web port)."""
    if not spec or spec == "web":
        return DEFAULT_HOST, DEFAULT_WEB_PORT
    host, _, port = spec.rpartition(":")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--web {spec!r}: expected PORT or HOST:PORT")
    return host.strip("[]") or DEFAULT_HOST, int(port)


def grpc_port_for(web_port: int) -> int:
    """The gRPC proxy's port beside the web port (9090 -> 9876, Rerun's own defaults)."""
    return 9876 if web_port == DEFAULT_WEB_PORT else web_port + 1


def web_url(host: str = DEFAULT_HOST, web_port: int | None = None) -> str:
    """The address to open in a browser: the viewer page, pointed at the proxy."""
    port = web_port or DEFAULT_WEB_PORT
    shown = socket.gethostname() if host in ("0.0.0.0", "::") else host
    proxy = f"rerun+http://{shown}:{grpc_port_for(port)}/proxy"
    return f"http://{shown}:{port}/?url={urllib.parse.quote(proxy, safe='')}"


def _listening(host: str, port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1" if host in ("0.0.0.0", "::") else host, port)) == 0


def rerun_binary() -> str:
    """The viewer binary itself: `.venv/bin/rerun` is a Python wrapper that runs it as its
    own child, which a signal to the wrapper (or the wrapper's death) would leave behind."""
    if os.environ.get("RERUN_CLI_PATH"):
        return os.environ["RERUN_CLI_PATH"]
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.exists():
            return str(exe)
    except ImportError:
        pass
    return shutil.which("rerun") or "rerun"


class WebViewer:
    """The `rerun --serve-web` child; `proxy` is the URI the recording connects to."""

    def __init__(self, host: str, web_port: int, memory_limit: str = "25%") -> None:
        self.host, self.web_port = host, web_port
        self.grpc_port = grpc_port_for(web_port)
        deadline = time.monotonic() + FREE_WAIT_S  # a previous viewer's server on its way out
        while _listening(host, web_port) or _listening(host, self.grpc_port):
            if time.monotonic() > deadline:
                raise OSError(
                    f"port {web_port} or {self.grpc_port} on {host} is in use (another web"
                    " viewer?); choose another with web:HOST:PORT"
                )
            time.sleep(0.1)
        cmd = [rerun_binary(), "--serve-web", "--bind", host]
        cmd += ["--port", str(self.grpc_port), "--web-viewer-port", str(web_port)]
        cmd += ["--server-memory-limit", memory_limit]
        self.proc = subprocess.Popen(
            dies_with_parent(cmd),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        deadline = time.monotonic() + START_S
        while not (_listening(host, self.grpc_port) and _listening(host, web_port)):
            if self.proc.poll() is not None:  # it could not bind, or failed otherwise
                err = self.proc.stderr.read().decode(errors="replace") if self.proc.stderr else ""
                last = [ln for ln in err.splitlines() if ln.strip()][-1:] or ["no output"]
                raise OSError(f"the web viewer did not start: {last[0]}")
            if time.monotonic() > deadline:
                self.close()
                raise OSError(f"the web viewer did not listen within {START_S:.0f} s")
            time.sleep(0.1)
        if self.proc.stderr is not None:
            self.proc.stderr.close()  # nothing reads it from here on; the child's logs go nowhere
        local = "127.0.0.1" if host in ("0.0.0.0", "::") else host
        self.proxy = f"rerun+http://{local}:{self.grpc_port}/proxy"
        self.url = web_url(host, web_port)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(1.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
