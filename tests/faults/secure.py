"""The secure Zenoh configs with fresh credentials, for tests: `forcefield credentials --out`.

`provision(dst)` writes a provisioned copy of deploy/zenoh/secure/ (and with `tls`,
secure-tls/ and its certificates) under `dst`, exactly as a deployment does once per chair,
and returns every file by name ('router-dev', 'users-chair', 'arbiter', ...).
"""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

from tools import credentials
from tools.identities import SECURE_DIR, ZENOH_DIR

__all__ = ["SECURE_DIR", "password", "provision", "session_config"]


def provision(dst: Path, enable: tuple[str, ...] = (), tls: bool = False) -> dict[str, Path]:
    files = credentials.provision_passwords(ZENOH_DIR, dst, list(enable))
    if tls:
        tls_files = credentials.provision_tls(ZENOH_DIR, dst, list(enable), [], 30)
        files.update({f"tls-{k}": v for k, v in tls_files.items()})
    return files


def password(users: Path, identity: str) -> str:
    for line in users.read_text().splitlines():
        user, _, pw = line.partition(":")
        if user == identity:
            return pw
    raise KeyError(identity)


def session_config(
    endpoint: str, user: str | None = None, pw: str | None = None, timeout_ms: int = -1
) -> zenoh.Config:
    """A client session to `endpoint`, with or without credentials."""
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("connect/timeout_ms", str(timeout_ms))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    if user is not None:
        c.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        c.insert_json5("transport/auth/usrpwd/password", json.dumps(pw))
    return c
