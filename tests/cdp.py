"""Headless Chromium driven over the DevTools protocol on a pipe (--remote-debugging-pipe:
JSON messages ended by a NUL byte, on the child's fds 3 and 4): no WebSocket client."""

from __future__ import annotations

import base64
import fcntl
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from typing import Any

from tools.common import terminate

_ONTO_3_AND_4 = (  # a fresh interpreter: fds argv[1], argv[2] onto 3, 4, then exec the rest
    "import os, sys\n"
    "a, b = int(sys.argv[1]), int(sys.argv[2])\n"
    "os.dup2(a, 3)\n"
    "os.dup2(b, 4)\n"
    "os.close(a)\n"
    "os.close(b)\n"
    "os.execvp(sys.argv[3], sys.argv[3:])\n"
)

FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-unsafe-swiftshader",  # software WebGL for the Rerun viewer
    "--window-size=960,600",
)


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


class Browser:
    def __init__(self) -> None:
        exe = chromium()
        assert exe, "no chromium"
        self.profile = tempfile.mkdtemp(prefix="ff-chromium-")
        to_child_r, self._w = os.pipe()
        self._r, from_child_w = os.pipe()
        os.set_inheritable(to_child_r, True)
        os.set_inheritable(from_child_w, True)

        # the child's fds 3 (commands in) and 4 (replies out), put there by a launcher, not by
        # a preexec_fn: Python in a forked child of this threaded process (Zenoh, Rerun's
        # after-fork handler) can wait for ever before it execs
        a = fcntl.fcntl(to_child_r, fcntl.F_DUPFD, 10)  # out of the way of 3 and 4
        b = fcntl.fcntl(from_child_w, fcntl.F_DUPFD, 10)
        os.close(to_child_r)
        os.close(from_child_w)
        os.set_inheritable(a, True)
        os.set_inheritable(b, True)
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _ONTO_3_AND_4, str(a), str(b),
             exe, *FLAGS, f"--user-data-dir={self.profile}", "--remote-debugging-pipe",
             "about:blank"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            pass_fds=(a, b),
        )  # fmt: skip
        os.close(a)
        os.close(b)
        self._id = 0
        self._buf = b""

    def call(self, method: str, session: str | None = None, timeout: float = 30.0,
             **params: Any) -> dict:  # fmt: skip
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    return reply.get("result", {})
            import select

            ready, _, _ = select.select([self._r], [], [], 0.5)
            if ready:
                chunk = os.read(self._r, 1 << 20)
                if not chunk:
                    raise RuntimeError("chromium closed the pipe")
                self._buf += chunk
        raise TimeoutError(method)

    def open(self, url: str) -> str:
        target = self.call("Target.createTarget", url=url)["targetId"]
        return self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]

    def screenshot(self, session: str) -> bytes:
        data = self.call("Page.captureScreenshot", session=session, format="png")["data"]
        return base64.b64decode(data)

    def close(self) -> None:
        terminate([self.proc], timeout=5.0)
        os.close(self._w)
        os.close(self._r)
        shutil.rmtree(self.profile, ignore_errors=True)
