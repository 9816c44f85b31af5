"""Who may do what on a chair's bus: the one table the Zenoh configs are made from.

Each identity is one job (`IDENTITIES`): the topics it may put, the services whose keys
(`alive/<service>`, `alive/<service>/<zid>`, `owner/<service>/*`, `params/<service>`,
`stats/<service>`) it may declare and answer on, the queries it may ask, and whether it may connect only over the
chair's own loopback (`local`: its credentials are useless off the chair). From it come
the routers' access control and size limits, every identity's client config, and the
table in docs/safety.md; `forcefield credentials` fills in the secrets.

Profiles: `dev`, the two-host development split (the sim on a laptop, so the `sim`
identity may put sensor data from off the chair), and `chair`, a real chair (sensor data
only from the chair's own `sensors`, over loopback). Remote driving (`remote-driver`, the
joystick topic from off the chair) gets credentials in neither until the owner asks
(`forcefield credentials --enable remote-driver`).

Adding an identity (a ROS 2 bridge, say): one `Identity` row, then
`python -m tools.identities` rewrites deploy/zenoh/; tests/test_identities.py checks the
files match the table and that the row's rights are what its job needs.
"""

from __future__ import annotations

import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shared import messages
from shared.config import DEPLOY_DIR

ZENOH_DIR = DEPLOY_DIR / "zenoh"
SECURE_DIR = ZENOH_DIR / "secure"
TLS_DIR = ZENOH_DIR / "secure-tls"
PROFILES = ("dev", "chair")
BOTH = PROFILES
PORT = 7447
CHAIR_LINK = f"192.168.50.1:{PORT}"  # the chair's address on its link; --connect overrides
LOOPBACK = f"127.0.0.1:{PORT}"
LOOPBACK_INTERFACE = "lo"
PLACEHOLDER = "change-me-{}"
REPO_PREFIX = "deploy/zenoh"  # paths in the configs are relative to the checkout
MAX_MESSAGE_SIZE = 32 * messages.MIB  # defragmentation buffer: past the largest topic's


@dataclass(frozen=True)
class Identity:
    name: str
    job: str
    puts: tuple[str, ...] = ()  # topics, or patterns such as sensors/**
    services: tuple[str, ...] = ()  # whose alive/params/stats keys it may declare
    queries: tuple[str, ...] = ()  # 'params' (which is how they are set), 'stats'
    local: bool = False  # only over the chair's loopback
    profiles: tuple[str, ...] = BOTH
    enabled: bool = True  # False: no credentials unless the owner enables it

    @property
    def endpoint(self) -> str:
        return LOOPBACK if self.local else CHAIR_LINK


IDENTITIES: tuple[Identity, ...] = (
    Identity(
        "arbiter",
        "the DLAFF arbiter: the only one that may command the motor driver",
        puts=("arbiter/command", "arbiter/field"),
        services=("arbiter",),
        local=True,
    ),
    Identity(
        "motor",
        "the motor driver: wheel demands to the drive, the drive's state",
        puts=("motor/command", "motor/state"),
        services=("motor",),
        local=True,
    ),
    Identity(
        "perception",
        "perception: the layers the arbiter decides from",
        puts=("perception/layers",),
        services=("perception",),
        local=True,
    ),
    Identity(
        "sensors",
        "the chair's own depth cameras and LIDAR",
        puts=("sensors/**",),
        services=("sensors",),
        local=True,
    ),
    Identity(
        "joystick",
        "the joystick gateway on the chair (the controller's serial bridge, a js device)",
        puts=("joystick",),
        services=("joystick",),
        local=True,
    ),
    Identity(
        "bridge",
        "the single-port serial bridge (ptys on the chair; puts nothing on the bus)",
        services=("bridge",),
        local=True,
    ),
    Identity(
        "ros2",
        "the ROS 2 bridge on the chair (docs/ros2.md): ROS 2 sensor drivers, odom and cmd_vel"
        " in; never a wheel command",
        puts=("joystick", "sensors/**", "motor/state"),
        services=("ros2",),
        local=True,
    ),
    Identity("record", "the recorder: reads everything", services=("record",)),
    Identity(
        "viewer",
        "the Rerun viewer and `up` on a laptop: reads everything, asks for stats",
        services=("view",),
        queries=("stats",),
    ),
    Identity(
        "monitor",
        "the set-up person's tools (status, params, `up` on the chair): reads, sets parameters"
        " within their bounds",
        queries=("params", "stats"),
    ),
    Identity(
        "sim",
        "the sim world on a development laptop: sensors, ground truth, the wheels' state",
        puts=("sensors/**", "sim/**", "motor/state", "clock"),
        services=("sim",),
        profiles=("dev",),
    ),
    Identity(
        "remote-driver",
        "a joystick off the chair (a laptop, a carer's tablet): only when the owner enables it",
        puts=("joystick",),
        services=("joystick",),
        enabled=False,
    ),
)


def identity(name: str) -> Identity:
    for i in IDENTITIES:
        if i.name == name:
            return i
    raise KeyError(f"{name}: no such identity (known: {', '.join(i.name for i in IDENTITIES)})")


def in_profile(profile: str) -> list[Identity]:
    return [i for i in IDENTITIES if profile in i.profiles]


def _keys(topics: tuple[str, ...]) -> list[str]:
    return [f"forcefield/*/{t}" for t in topics]


# ---------------------------------------------------------------- the router


def size_filters() -> list[dict[str, Any]]:
    """Zenoh's low_pass_filter: every topic's size limit (`messages.MAX_PAYLOAD`), one
    filter per limit (several that match a key all apply: the key sets must not overlap),
    and the queries and replies of params/stats."""
    by_limit: dict[int, list[str]] = {}
    further = {prefix.rstrip("/") for prefix in messages.CAMERA_TOPIC_PREFIXES}
    for topic, limit in messages.MAX_PAYLOAD.items():
        by_limit.setdefault(limit, []).append(f"forcefield/*/{topic}")
        if topic in further:  # a further camera's topics, sensors/depth/<name>: the same
            by_limit[limit].append(f"forcefield/*/{topic}/*")
    out = [
        {
            "id": f"size-{limit}",
            "flows": ["ingress"],
            "messages": ["put", "delete"],
            "key_exprs": keys,
            "size_limit": limit,
        }
        for limit, keys in sorted(by_limit.items())
    ]
    for what, limit in (
        ("query", messages.MAX_QUERY_PAYLOAD),
        ("reply", messages.MAX_REPLY_PAYLOAD),
    ):
        out.append(
            {
                "id": f"size-{what}",
                "flows": ["ingress"],
                "messages": [what],
                "key_exprs": ["forcefield/*/params/*", "forcefield/*/stats/*"],
                "size_limit": limit,
            }
        )
    return out


def access_control(profile: str, auth: str) -> dict[str, Any]:
    """Default deny; everyone reads; each identity its own puts, keys and queries."""
    rules: list[dict[str, Any]] = [
        {
            # ingress: subscribe; egress: the router tells a publisher who subscribes (a
            # publisher with no known subscriber sends nothing)
            "id": "read",
            "permission": "allow",
            "flows": ["ingress", "egress"],
            "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
            "key_exprs": ["forcefield/**"],
        },
        {
            "id": "deliver",
            "permission": "allow",
            "flows": ["egress"],
            "messages": [
                "put",
                "delete",
                "query",
                "reply",
                "liveliness_token",
                "declare_queryable",
            ],
            "key_exprs": ["forcefield/**"],
        },
    ]
    subjects: list[dict[str, Any]] = [{"id": "everyone"}]
    policies: list[dict[str, Any]] = [{"rules": ["read", "deliver"], "subjects": ["everyone"]}]
    for ident in in_profile(profile):
        mine = []
        if ident.puts:
            rules.append(_rule(f"{ident.name}-put", ["put"], _keys(ident.puts)))
            mine.append(f"{ident.name}-put")
        if ident.services:
            # alive/<s>, the identity token alive/<s>/<zid>, and the one-owner claim of the
            # service's actuator or devices, owner/<s>/<since>-<pid>@<host> (Bus.claim)
            alive = [
                k for s in ident.services for k in (f"alive/{s}", f"alive/{s}/*", f"owner/{s}/*")
            ]
            rules.append(_rule(f"{ident.name}-alive", ["liveliness_token"], _keys(tuple(alive))))
            answer = tuple(f"{q}/{s}" for s in ident.services for q in ("params", "stats"))
            rules.append(
                _rule(f"{ident.name}-answer", ["declare_queryable", "reply"], _keys(answer))
            )
            mine += [f"{ident.name}-alive", f"{ident.name}-answer"]
        if ident.queries:
            rules.append(
                _rule(
                    f"{ident.name}-query", ["query"], _keys(tuple(f"{q}/*" for q in ident.queries))
                )
            )
            mine.append(f"{ident.name}-query")
        if not mine:
            continue
        subject: dict[str, Any] = {"id": ident.name}
        subject["cert_common_names" if auth == "tls" else "usernames"] = [ident.name]
        if ident.local:
            subject["interfaces"] = [LOOPBACK_INTERFACE]
        subjects.append(subject)
        policies.append({"rules": mine, "subjects": [ident.name]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _rule(rid: str, msgs: list[str], keys: list[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "permission": "allow",
        "flows": ["ingress"],
        "messages": msgs,
        "key_exprs": keys,
    }


def _transport(extra: dict[str, Any] | None = None) -> dict[str, Any]:
    link: dict[str, Any] = {
        "tx": {"lease": 1000, "keep_alive": 4},
        "rx": {"max_message_size": MAX_MESSAGE_SIZE},
    }
    out: dict[str, Any] = {"link": link}
    for k, v in (extra or {}).items():
        if k == "link":
            link.update(v)
        else:
            out[k] = v
    return out


SCOUTING = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


def users_file(profile: str, base: str = f"{REPO_PREFIX}/secure") -> str:
    return f"{base}/users-{profile}.txt"


def certs_dir(base: str = f"{REPO_PREFIX}/secure-tls") -> str:
    return f"{base}/certs"


def router_config(profile: str | None, auth: str = "usrpwd", base: str | None = None) -> dict:
    """profile None: the default, unauthenticated loopback router (deploy/zenoh/router.json5)."""
    conf: dict[str, Any] = {"mode": "router", "scouting": SCOUTING}
    scheme = "tls" if auth == "tls" else "tcp"
    conf["listen"] = {"endpoints": [f"{scheme}/{LOOPBACK}"]}
    if profile is None:
        conf["transport"] = _transport()
    elif auth == "tls":
        certs = certs_dir(base or f"{REPO_PREFIX}/secure-tls")
        conf["transport"] = _transport(
            {
                "link": {
                    "protocols": ["tls"],
                    "tls": {
                        "root_ca_certificate": f"{certs}/ca.pem",
                        "listen_private_key": f"{certs}/router.key",
                        "listen_certificate": f"{certs}/router.pem",
                        "enable_mtls": True,
                        "close_link_on_expiration": True,
                    },
                }
            }
        )
    else:
        users = users_file(profile, base or f"{REPO_PREFIX}/secure")
        conf["transport"] = _transport({"auth": {"usrpwd": {"dictionary_file": users}}})
    conf["low_pass_filter"] = size_filters()
    if profile is not None:
        conf["access_control"] = access_control(profile, auth)
    return conf


def client_config(ident: Identity, auth: str = "usrpwd", base: str | None = None) -> dict:
    scheme = "tls" if auth == "tls" else "tcp"
    conf: dict[str, Any] = {
        "mode": "client",
        "connect": {
            "endpoints": [f"{scheme}/{ident.endpoint}"],
            "timeout_ms": -1,
            "exit_on_failure": False,
        },
        "scouting": SCOUTING,
    }
    if auth == "tls":
        certs = certs_dir(base or f"{REPO_PREFIX}/secure-tls")
        conf["transport"] = _transport(
            {
                "link": {
                    "protocols": ["tls"],
                    "tls": {
                        "root_ca_certificate": f"{certs}/ca.pem",
                        "connect_private_key": f"{certs}/{ident.name}.key",
                        "connect_certificate": f"{certs}/{ident.name}.pem",
                        "enable_mtls": True,
                        "verify_name_on_connect": True,
                    },
                }
            }
        )
    else:
        conf["transport"] = _transport(
            {"auth": {"usrpwd": {"user": ident.name, "password": PLACEHOLDER.format(ident.name)}}}
        )
    return conf


# ---------------------------------------------------------------- the files

GENERATED = (
    "// Made by `python -m tools.identities` from tools/identities.py: edit the table there.\n"
)


def _comment(text: str) -> str:
    return "".join(f"// {line}\n" if line else "//\n" for line in text.splitlines())


def render(conf: dict, about: str) -> str:
    return _comment(about) + GENERATED + json.dumps(conf, indent=2) + "\n"


def _rights(ident: Identity) -> str:
    parts = []
    if ident.puts:
        parts.append("puts " + ", ".join(ident.puts))
    if ident.services:
        parts.append("is " + ", ".join(ident.services))
    if ident.queries:
        parts.append("queries " + ", ".join(ident.queries))
    return "; ".join(parts) or "reads only"


def files(base: Path = ZENOH_DIR) -> dict[Path, str]:
    """Every generated config: path -> text (secrets as placeholders)."""
    out: dict[Path, str] = {}
    out[base / "router.json5"] = render(
        router_config(None),
        "The local router every service connects to by default: loopback only, no scouting,\n"
        "no authentication (anything on this machine may use the bus), the size limits of\n"
        "every topic (low_pass_filter, shared/messages.py MAX_PAYLOAD).",
    )
    for auth, sub in (("usrpwd", "secure"), ("tls", "secure-tls")):
        how = (
            "user/password (users-<profile>.txt)"
            if auth == "usrpwd"
            else "mutual TLS: client certificates from the chair's own CA, subjects by common name"
        )
        for profile in PROFILES:
            what = (
                "the two-host DEVELOPMENT split: the sim on a laptop (identity `sim`) may put"
                " sensor data"
                if profile == "dev"
                else "a REAL CHAIR: sensor data only from the chair's own `sensors`, over loopback"
            )
            out[base / sub / f"router-{profile}.json5"] = render(
                router_config(profile, auth),
                f"The chair's router, {what}.\nAuthentication: {how}. Access control: default"
                " deny; see docs/safety.md\nfor the table and `forcefield credentials` for the"
                " secrets. Listens on loopback;\n`--listen` adds the chair's link address.",
            )
        for ident in IDENTITIES:
            where = (
                "over the chair's loopback only (the router refuses it elsewhere)"
                if ident.local
                else "from the chair or another host"
            )
            enable = (
                ""
                if ident.enabled
                else "\nDisabled until the owner runs `forcefield credentials --enable"
                f" {ident.name}`."
            )
            out[base / sub / f"{ident.name}.json5"] = render(
                client_config(ident, auth),
                f"Identity `{ident.name}`: {ident.job}.\nMay: {_rights(ident)}; connects"
                f" {where}.\nProfiles: {', '.join(ident.profiles)}.{enable}",
            )
    for profile in PROFILES:
        out[base / "secure" / f"users-{profile}.txt"] = "".join(
            f"{i.name}:{PLACEHOLDER.format(i.name)}\n" for i in in_profile(profile) if i.enabled
        )
    return out


_PASSWORD = re.compile(r'("password":\s*")[^"]*(")')
_USER_LINE = re.compile(r"^([^:\n]+):.*$", re.MULTILINE)


def mask(path: Path, text: str) -> str:
    """`text` with its secrets back to the placeholders: what `files` would write."""
    if path.suffix == ".txt":
        return _USER_LINE.sub(lambda m: f"{m.group(1)}:{PLACEHOLDER.format(m.group(1))}", text)
    user = re.search(r'"user":\s*"([^"]*)"', text)
    if user is None:
        return text
    return _PASSWORD.sub(
        lambda m: m.group(1) + PLACEHOLDER.format(user.group(1)) + m.group(2), text
    )


def write(base: Path = ZENOH_DIR) -> list[Path]:
    """Write what changed; a file that differs only by its provisioned secrets is kept."""
    written = []
    for path, text in files(base).items():
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists() and mask(path, path.read_text()) == text:
            continue
        path.write_text(text)
        written.append(path)
    return written


def markdown_table() -> str:
    """The identities as docs/safety.md shows them."""
    rows = [
        "| identity | job | may put | is (alive, params, stats) | may query | connects | profiles |"
    ]
    rows.append("|---|---|---|---|---|---|---|")
    for i in IDENTITIES:
        rows.append(
            f"| `{i.name}` | {i.job} | {', '.join(i.puts) or '-'} | {', '.join(i.services) or '-'}"
            f" | {', '.join(i.queries) or '-'} | {'chair loopback only' if i.local else 'anywhere'}"
            f" | {', '.join(i.profiles)}{'' if i.enabled else ' (when enabled)'} |"
        )
    return "\n".join(rows)


if __name__ == "__main__":
    for p in write():
        print(f"wrote {p.relative_to(DEPLOY_DIR.parent)}", file=sys.stderr)
    sys.exit(0)
