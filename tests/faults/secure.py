"""The shipped secure Zenoh configs with fresh credentials, for tests and as the recipe.

`provision(dst)` copies deploy/zenoh/secure/ into `dst`, replacing every placeholder
password with a random one (in users.txt and in the client files alike) and pointing the
router at the copied dictionary: what a deployment does once per chair.
"""

from __future__ import annotations

import json
import re
import secrets
from pathlib import Path

import zenoh

from shared.config import DEPLOY_DIR

SECURE_DIR = DEPLOY_DIR / "zenoh" / "secure"
PLACEHOLDER = re.compile(r"change-me-([a-z]+)")
DICTIONARY = "deploy/zenoh/secure/users.txt"


def provision(dst: Path) -> dict[str, Path]:
    """Config file per identity ('router', 'arbiter', ..., 'laptop') in `dst`."""
    dst.mkdir(parents=True, exist_ok=True)
    passwords: dict[str, str] = {}

    def fresh(m: re.Match[str]) -> str:
        return passwords.setdefault(m.group(1), secrets.token_hex(16))

    users = dst / "users.txt"
    users.write_text(PLACEHOLDER.sub(fresh, (SECURE_DIR / "users.txt").read_text()))
    out = {}
    for src in sorted(SECURE_DIR.glob("*.json5")):
        text = PLACEHOLDER.sub(fresh, src.read_text()).replace(DICTIONARY, str(users))
        (dst / src.name).write_text(text)
        out[src.stem] = dst / src.name
    out["users"] = users
    return out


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
