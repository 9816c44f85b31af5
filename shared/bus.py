"""The bus: Zenoh sessions, key names, liveliness, parameters, and the hand-off of samples.

Services never build key strings or JSON5 by hand: `Bus` opens a session from a config in
`deploy/zenoh/`, names every key `forcefield/<chair>/<topic>`, declares the liveliness
token `forcefield/<chair>/alive/<service>` and serves `forcefield/<chair>/params/<service>`
and `forcefield/<chair>/stats/<service>`, and says which session it is with a second token,
`alive/<service>/<zid>` (`identity_key`). Zenoh's callbacks only copy bytes into an inbox;
decoding, parameter changes and query replies happen on the service's own thread in
`Bus.poll()`, so no Zenoh call is ever made inside a Zenoh callback.
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import os
import re
import socket
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from shared import messages
from shared.config import DEPLOY_DIR, REPO_ROOT, ConfigError, Params
from shared.messages import DecodeError, Envelope

ROOT = "forcefield"
DEFAULT_CHAIR_ID = "chair0"
DEFAULT_ZENOH_CONFIG = DEPLOY_DIR / "zenoh" / "client.json5"
ROUTER_ZENOH_CONFIG = DEPLOY_DIR / "zenoh" / "router.json5"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
INBOX_LIMIT = 2000
LOG_EVERY_S = 5.0
OPEN_TRY_S = 0.5  # one bounded connection attempt: a signal waits at most this long
UNREACHABLE_SAY_S = 1.0  # then the service names the endpoint it cannot reach (within 3 s)
UNREACHABLE_REPEAT_S = 30.0
CLAIM_SETTLE_S = 0.3  # two owners that start together see each other's claim by then

_RUST_WHERE = re.compile(r"\s*\bat\s+\S+\.rs:\d+\.?")


def zenoh_error_text(exc: BaseException) -> str:
    """A Zenoh error for people: without the library's Rust source path
    ("Timeout! at /root/.cargo/.../orchestrator.rs:388." -> "Timeout!")."""
    return _RUST_WHERE.sub("", str(exc)).strip() or type(exc).__name__


class Stopped(Exception):
    """The stop event was set while waiting to join the bus."""


class OwnershipError(Exception):
    """Another live process owns what this one would drive (the motors, a port)."""


def key(chair_id: str, topic: str) -> str:
    return f"{ROOT}/{chair_id}/{topic}"


def topic_of(chair_id: str, key_expr: str) -> str:
    prefix = f"{ROOT}/{chair_id}/"
    return key_expr[len(prefix) :] if key_expr.startswith(prefix) else key_expr


@dataclass(frozen=True)
class BusConfig:
    """Where and how a service joins the bus."""

    chair_id: str = DEFAULT_CHAIR_ID
    zenoh_config: Path = DEFAULT_ZENOH_CONFIG
    connect: tuple[str, ...] = ()  # overrides the config file's endpoints when given
    listen: tuple[str, ...] = ()
    mode: str = ""  # overrides the config file's mode when given

    def zenoh(self) -> zenoh.Config:
        try:
            conf = zenoh.Config.from_file(str(self.zenoh_config))
        except Exception as exc:  # noqa: BLE001 - zenoh raises its own error type
            raise ConfigError(f"{self.zenoh_config}: not a valid Zenoh config: {exc}") from None
        if self.mode:
            conf.insert_json5("mode", json.dumps(self.mode))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        conf.insert_json5("scouting/multicast/enabled", "false")
        check_secrets(conf, self.zenoh_config)
        return conf

    def endpoints(self) -> str:
        conf = self.zenoh()
        mode = json.loads(conf.get_json("mode") or '"peer"')
        parts = [f"mode {mode}"]
        for what in ("connect", "listen"):
            eps = json.loads(conf.get_json(f"{what}/endpoints") or "[]")
            if isinstance(eps, dict):
                eps = eps.get(mode, [])
            if eps and (what == "connect" or mode != "client"):
                parts.append(f"{what} " + ",".join(eps))
        return "; ".join(parts)

    def connect_endpoints(self) -> list[str]:
        return connect_endpoints(self.zenoh())


def connect_endpoints(conf: zenoh.Config) -> list[str]:
    mode = json.loads(conf.get_json("mode") or '"peer"')
    eps = json.loads(conf.get_json("connect/endpoints") or "[]")
    return list(eps.get(mode, []) if isinstance(eps, dict) else eps)


def _connect_timeout_ms(conf: zenoh.Config) -> int | None:
    mode = json.loads(conf.get_json("mode") or '"peer"')
    raw = conf.get_json("connect/timeout_ms")
    value = json.loads(raw) if raw else None
    if isinstance(value, dict):
        value = value.get(mode)
    return int(value) if isinstance(value, int | float) else None


def open_session(
    conf: zenoh.Config,
    stop: threading.Event | None = None,
    log: logging.Logger | None = None,
    give_up_s: float | None = None,
) -> zenoh.Session:
    """`zenoh.open`, honouring `stop` while the router cannot be reached.

    A config that waits for its router (`connect/timeout_ms` -1, the services' default)
    would block in `zenoh.open` where no signal handler runs. Instead each attempt is
    bounded to OPEN_TRY_S and `stop` is checked between attempts (raises `Stopped`);
    after UNREACHABLE_SAY_S the endpoint is named on the log, and again every 30 s.
    `give_up_s` ends the wait with the last error. A bounded config opens as it is.
    """
    endpoints = connect_endpoints(conf)
    mode = json.loads(conf.get_json("mode") or '"peer"')
    if not endpoints or mode == "router" or _connect_timeout_ms(conf) != -1:
        return zenoh.open(conf)
    conf.insert_json5("connect/timeout_ms", json.dumps(int(OPEN_TRY_S * 1000)))
    t0 = time.monotonic()
    say_at = t0 + UNREACHABLE_SAY_S
    while True:
        if stop is not None and stop.is_set():
            raise Stopped
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            now = time.monotonic()
            if give_up_s is not None and now - t0 >= give_up_s:
                raise
            if now >= say_at and log is not None and not (stop is not None and stop.is_set()):
                log.warning(
                    "cannot reach the router at %s after %.1f s (%s); still trying",
                    ", ".join(endpoints),
                    now - t0,
                    zenoh_error_text(exc),
                )
                say_at = now + UNREACHABLE_REPEAT_S


PLACEHOLDER_SECRET = "change-me-"
CREDENTIALS_HINT = "run `forcefield credentials` (docs/safety.md, Provisioning the credentials)"


def _get(conf: zenoh.Config, path: str) -> Any:
    try:
        return json.loads(conf.get_json(path))
    except Exception:  # noqa: BLE001 - an unset key is reported in Zenoh's own way
        return None


def _resolve(path: str | Path) -> Path:
    """A path in a config: as given if it exists (Zenoh opens it from the working
    directory), else relative to the checkout (where the services normally run)."""
    p = Path(path)
    return p if p.is_absolute() or p.exists() else REPO_ROOT / p


def _private(p: Path, source: Path, what: str) -> None:
    mode = p.stat().st_mode & 0o777
    if mode & 0o077:
        raise ConfigError(
            f"{source}: {what} {p} is readable by others (mode {mode:04o}); chmod 600 it"
        )


def check_secrets(conf: zenoh.Config, source: Path) -> None:
    """Refuse the shipped placeholder passwords, missing TLS files and readable secrets.

    A secure profile whose passwords are still `change-me-*` (a router whose dictionary
    holds one, a client configured with one), or whose TLS key or certificate is missing,
    will not start: the error names the file and the way out (`forcefield credentials`).
    A file holding a secret must be readable by its owner only.
    """
    user = _get(conf, "transport/auth/usrpwd/user")
    password = _get(conf, "transport/auth/usrpwd/password")
    if isinstance(password, str):
        if password.startswith(PLACEHOLDER_SECRET):
            raise ConfigError(
                f"{source}: the password of identity {user!r} is the shipped placeholder;"
                f" {CREDENTIALS_HINT}"
            )
        _private(_resolve(source), source, "the client config, which holds a password,")
    dictionary = _get(conf, "transport/auth/usrpwd/dictionary_file")
    if isinstance(dictionary, str):
        path = _resolve(dictionary)
        if not path.exists():
            raise ConfigError(f"{source}: the password dictionary {dictionary} does not exist")
        stale = [
            line.partition(":")[0]
            for line in path.read_text().splitlines()
            if line.partition(":")[2].startswith(PLACEHOLDER_SECRET)
        ]
        if stale:
            raise ConfigError(
                f"{source}: {path} still holds the placeholder password of"
                f" {', '.join(stale)}; {CREDENTIALS_HINT}"
            )
        _private(path, source, "the password dictionary")
    tls_hint = "run `forcefield credentials --tls`"
    for what in (
        "root_ca_certificate",
        "listen_certificate",
        "connect_certificate",
        "listen_private_key",
        "connect_private_key",
    ):
        name = _get(conf, f"transport/link/tls/{what}")
        if not isinstance(name, str):
            continue
        path = _resolve(name)
        if not path.exists():
            raise ConfigError(f"{source}: the TLS file {name} ({what}) does not exist; {tls_hint}")
        if what.endswith("private_key"):
            _private(path, source, f"the TLS private key ({what})")


@dataclass
class Received:
    topic: str
    msg: Any
    envelope: Envelope
    recv_ns: int
    payload: bytes


@dataclass
class TopicStats:
    received: int = 0
    decode_errors: int = 0
    dropped_overflow: int = 0
    superseded: int = 0  # keep-latest topics: older samples replaced before they were read
    oversized: int = 0  # payload or attachment past the topic's limit: dropped uncopied
    published: int = 0
    last_error: str = ""
    _logged_at: float = field(default=0.0, repr=False)
    _unlogged: int = field(default=0, repr=False)
    _oversized_logged: int = field(default=0, repr=False)
    _oversized_logged_at: float = field(default=-LOG_EVERY_S, repr=False)

    def as_dict(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}


class Publisher:
    """Encodes, numbers and stamps every sample of one topic."""

    def __init__(self, bus: Bus, topic: str, express: bool) -> None:
        self._bus = bus
        self.topic = topic
        self._seq = 0
        self._pub = bus.session.declare_publisher(
            key(bus.config.chair_id, topic),
            express=express,
            congestion_control=zenoh.CongestionControl.DROP,
        )

    def put(self, msg: Any) -> int:
        """Publish `msg`; returns its sequence number."""
        return self.put_raw(messages.encode(self.topic, msg))

    def put_raw(self, payload: bytes, seq: int | None = None, sent_ns: int | None = None) -> int:
        self._seq = self._seq + 1 if seq is None else seq
        env = Envelope(
            self._seq, time.time_ns() if sent_ns is None else sent_ns, self._bus.source_id
        )
        self._pub.put(payload, attachment=env.pack())
        self._bus.stats(self.topic).published += 1
        return self._seq


class Bus:
    """One service's Zenoh session and everything it declares on it."""

    def __init__(
        self,
        service: str,
        config: BusConfig | None = None,
        params: Params | None = None,
        log: logging.Logger | None = None,
        on_params: Callable[[Params], None] | None = None,
        stop: threading.Event | None = None,
    ) -> None:
        self.service = service
        self.stop = stop
        self.config = config or BusConfig()
        self.params = params
        self.on_params = on_params
        self.log = log or logging.getLogger(f"forcefield.{service}")
        self.source_id = os.urandom(16)
        self.session: zenoh.Session | None = None
        self._cond = threading.Condition()
        self._queue: collections.deque[tuple[str, bytes, bytes | None, int]] = collections.deque()
        self._latest: dict[str, tuple[str, bytes, bytes | None, int]] = {}
        self._queries: collections.deque[tuple[str, Any]] = collections.deque()
        self._stats: dict[str, TopicStats] = {}
        self._declared: list[Any] = []
        self.extra_stats: Callable[[], dict[str, Any]] | None = None
        self._alive = False
        self._claims: dict[str, str] = {}  # resource -> our claim's key chunk
        self._rival: str | None = None  # an older owner seen after we claimed

    # --- one owner per actuator and port (the brief's safety contract) ------------
    def claim(self, resource: str, what: str | None = None) -> None:
        """Refuse to run beside another live owner of `resource` on this chair.

        Each owner holds a liveliness token `forcefield/<chair>/owner/<resource>/<since>-
        <pid>@<host>`. A claim is refused (`OwnershipError`) when another token is there
        already, or, for two that start together, when after CLAIM_SETTLE_S an older one
        shows up (the older keeps running). Later, an older owner that appears (two buses
        joined) makes `poll()` raise `OwnershipError`.
        """
        assert self.session is not None, "Bus used outside its with-block"
        what = what or resource
        prefix = self.key(f"owner/{resource}")
        rivals = self._owners(prefix)
        if rivals:
            raise OwnershipError(self._rival_text(what, rivals[0]))
        mine = f"{time.time_ns():020d}-{os.getpid()}@{_key_safe(socket.gethostname())}"
        self._claims[resource] = mine
        self._declared.append(self.session.liveliness().declare_token(f"{prefix}/{mine}"))
        if self.stop is not None:
            self.stop.wait(CLAIM_SETTLE_S)
        else:
            time.sleep(CLAIM_SETTLE_S)
        older = [r for r in self._owners(prefix) if r < mine]
        if older:
            raise OwnershipError(self._rival_text(what, older[0]))

        def on_owner(sample: zenoh.Sample) -> None:
            chunk = str(sample.key_expr).rsplit("/", 1)[-1]
            if sample.kind == zenoh.SampleKind.PUT and chunk < mine:
                with self._cond:
                    self._rival = self._rival_text(what, chunk)
                    self._cond.notify()

        self._declared.append(self.session.liveliness().declare_subscriber(f"{prefix}/*", on_owner))

    def _owners(self, prefix: str) -> list[str]:
        assert self.session is not None
        mine = set(self._claims.values())
        chunks = [
            str(r.ok.key_expr).rsplit("/", 1)[-1]
            for r in self.session.liveliness().get(f"{prefix}/*", timeout=1.0)
            if r.ok is not None
        ]
        return sorted(c for c in chunks if c not in mine)

    def _rival_text(self, what: str, chunk: str) -> str:
        since, _, who = chunk.partition("-")
        pid, _, host = who.partition("@")
        try:
            when = time.strftime("%H:%M:%S", time.localtime(int(since) / 1e9))
        except ValueError:
            when = "?"
        return (
            f"another {what} is live on chair {self.config.chair_id} (pid {pid} on {host},"
            f" since {when}); refusing to run beside it"
        )

    # --- life cycle ---------------------------------------------------------------
    def __enter__(self) -> Bus:
        self.session = open_session(self.config.zenoh(), self.stop, self.log)
        try:
            chair = self.config.chair_id
            self._declared.append(
                self.session.declare_queryable(
                    key(chair, f"params/{self.service}"), lambda q: self._enqueue_query("params", q)
                )
            )
            self._declared.append(
                self.session.declare_queryable(
                    key(chair, f"stats/{self.service}"), lambda q: self._enqueue_query("stats", q)
                )
            )
        except BaseException:
            self.session.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self.session is None:
            return
        with self._cond:
            pending = list(self._queries)
            self._queries.clear()
        for _, q in pending:
            q.drop()
        for d in reversed(self._declared):
            with contextlib.suppress(Exception):  # closing goes on whatever one entity says
                d.undeclare()
        self._declared.clear()
        self._alive = False
        self.session.close()
        self.session = None

    # --- publishing and subscribing -----------------------------------------------
    def key(self, topic: str) -> str:
        return key(self.config.chair_id, topic)

    def publisher(self, topic: str, express: bool = True) -> Publisher:
        messages.msg_type(topic)
        assert self.session is not None, "Bus used outside its with-block"
        return Publisher(self, topic, express)

    def subscribe(self, topics: Iterable[str], latest: Iterable[str] = ()) -> None:
        """Subscribe to `topics` (every sample queued) and `latest` (only the newest kept)."""
        assert self.session is not None, "Bus used outside its with-block"
        for topic in topics:
            messages.msg_type(topic)
            self._declared.append(
                self.session.declare_subscriber(
                    self.key(topic), self._make_callback(topic, keep_latest=False)
                )
            )
        for topic in latest:
            messages.msg_type(topic)
            self._declared.append(
                self.session.declare_subscriber(
                    self.key(topic), self._make_callback(topic, keep_latest=True)
                )
            )

    def subscribe_raw(
        self, key_expr: str, callback: Callable[[str, bytes, bytes | None, int], None]
    ) -> None:
        """For the recorder and tools: raw bytes of every key under `key_expr`.

        `callback` runs on Zenoh's thread and must only copy and hand over.
        """
        assert self.session is not None

        def on_sample(s: zenoh.Sample) -> None:
            k = str(s.key_expr)
            topic = topic_of(self.config.chair_id, k)
            if self._oversized(topic, s):
                return
            callback(
                k,
                s.payload.to_bytes(),
                s.attachment.to_bytes() if s.attachment else None,
                time.time_ns(),
            )

        self._declared.append(self.session.declare_subscriber(key_expr, on_sample))

    def _oversized(self, topic: str, sample: zenoh.Sample) -> bool:
        """Past the topic's size limit (`messages.MAX_PAYLOAD`): counted, never copied."""
        att = sample.attachment
        if len(sample.payload) <= messages.max_payload(topic) and (
            att is None or len(att) <= messages.MAX_ATTACHMENT
        ):
            return False
        with self._cond:
            self.stats(topic).oversized += 1
            self._cond.notify()
        return True

    def _make_callback(self, topic: str, keep_latest: bool) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            if self._oversized(topic, sample):
                return
            att = sample.attachment
            item = (
                topic,
                sample.payload.to_bytes(),
                att.to_bytes() if att is not None else None,
                time.time_ns(),
            )
            with self._cond:
                if keep_latest:
                    if topic in self._latest:
                        self.stats(topic).superseded += 1
                    self._latest[topic] = item
                else:
                    if len(self._queue) >= INBOX_LIMIT:
                        self._queue.popleft()
                        self.stats(topic).dropped_overflow += 1
                    self._queue.append(item)
                self._cond.notify()

        return on_sample

    def _enqueue_query(self, kind: str, query: Any) -> None:
        with self._cond:
            self._queries.append((kind, query))
            self._cond.notify()

    def stats(self, topic: str) -> TopicStats:
        st = self._stats.get(topic)
        if st is None:
            st = self._stats[topic] = TopicStats()
        return st

    # --- the service thread's side ------------------------------------------------
    def poll(self, timeout: float = 0.05) -> list[Received]:
        """Wait up to `timeout` s for samples; answer queries; return decoded samples.

        Undecodable samples are dropped, counted and logged at most every 5 s per topic.
        The first call declares the liveliness token: a service is alive once its loop
        runs, with its subscriptions in place, so what is put after that reaches it.
        """
        if self._rival is not None:
            raise OwnershipError(self._rival)
        if not self._alive:
            assert self.session is not None, "Bus used outside its with-block"
            liveliness = self.session.liveliness()
            self._declared.append(
                liveliness.declare_token(
                    identity_key(self.config.chair_id, self.service, str(self.session.zid()))
                )
            )
            self._declared.append(liveliness.declare_token(self.key(f"alive/{self.service}")))
            self._alive = True
        with self._cond:
            if not (self._queue or self._latest or self._queries):
                self._cond.wait(timeout)
            raw = list(self._queue)
            self._queue.clear()
            raw.extend(self._latest.values())
            self._latest.clear()
            queries = list(self._queries)
            self._queries.clear()
        for kind, q in queries:
            self._answer(kind, q)
        self._log_oversized()
        out = []
        for topic, payload, att, recv_ns in raw:
            st = self.stats(topic)
            try:
                env = Envelope.unpack(topic, att)
                msg = messages.decode(topic, payload)
            except DecodeError as exc:
                st.decode_errors += 1
                st.last_error = exc.reason
                self._log_decode_error(topic, st, exc)
                continue
            st.received += 1
            out.append(Received(topic, msg, env, recv_ns, payload))
        return out

    def _log_decode_error(self, topic: str, st: TopicStats, exc: DecodeError) -> None:
        now = time.monotonic()
        st._unlogged += 1
        if now - st._logged_at >= LOG_EVERY_S:
            self.log.warning(
                "dropped %d undecodable sample(s) on %s (%d in all): %s",
                st._unlogged,
                topic,
                st.decode_errors,
                exc.reason,
            )
            st._logged_at = now
            st._unlogged = 0

    def _log_oversized(self) -> None:
        now = time.monotonic()
        for topic, st in list(self._stats.items()):
            new = st.oversized - st._oversized_logged
            if new and now - st._oversized_logged_at >= LOG_EVERY_S:
                self.log.warning(
                    "dropped %d oversized sample(s) on %s (%d in all; limit %d bytes)",
                    new,
                    topic,
                    st.oversized,
                    messages.max_payload(topic),
                )
                st._oversized_logged, st._oversized_logged_at = st.oversized, now

    def _answer(self, kind: str, query: Any) -> None:
        try:
            if kind == "stats":
                body: dict[str, Any] = {
                    "service": self.service,
                    "topics": {t: s.as_dict() for t, s in sorted(self._stats.items())},
                }
                if self.extra_stats is not None:
                    body.update(self.extra_stats())
                query.reply(self.key(f"{kind}/{self.service}"), json.dumps(body))
                return
            if query.payload is not None and len(query.payload) > messages.MAX_QUERY_PAYLOAD:
                query.reply_err(
                    json.dumps({"error": f"more than {messages.MAX_QUERY_PAYLOAD} bytes"})
                )
                return
            payload = query.payload.to_bytes() if query.payload is not None else b""
            if self.params is None:
                if payload:
                    query.reply_err(json.dumps({"error": f"{self.service} has no parameters"}))
                else:
                    query.reply(self.key(f"{kind}/{self.service}"), "{}")
                return
            if payload:
                try:
                    changes = json.loads(payload)
                    if not isinstance(changes, dict):
                        raise ConfigError("expected a JSON object of {name: value}")
                    self.params.update(changes)
                except (json.JSONDecodeError, ConfigError) as exc:
                    query.reply_err(json.dumps({"error": str(exc)}))
                    self.log.warning(
                        "refused parameters %s: %s", payload.decode(errors="replace"), exc
                    )
                    return
                self.log.info("parameters set: %s", json.dumps(changes))
                if self.on_params is not None:
                    self.on_params(self.params)
            query.reply(self.key(f"{kind}/{self.service}"), json.dumps(self.params.as_dict()))
        finally:
            query.drop()


def _key_safe(text: str) -> str:
    """A key chunk: no '/', no Zenoh wildcard or verbatim characters."""
    return re.sub(r"[/*$?#@\s]", "_", text) or "_"


def liveliness_key(chair_id: str, service: str = "*") -> str:
    return key(chair_id, f"alive/{service}")


def identity_key(chair_id: str, service: str = "*", zid: str = "*") -> str:
    """`alive/<service>/<zid>`: which session is `service`. Only the service's own identity
    may declare it (the secure routers' access control), so a tool can check that a reply
    on `params/<service>` or `stats/<service>` comes from that session (`replier_id`)."""
    return key(chair_id, f"alive/{service}/{zid}")
