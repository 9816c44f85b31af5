"""`forcefield status`: live services, message rate and age per topic, decode errors.

Services come from their liveliness tokens, rates from listening to every topic for
`--window` seconds, counters from each service's stats queryable. A service counts as
alive, and its counters are shown, only when exactly one session holds its identity token
(`alive/<service>/<zid>`) and that session alone answers on `stats/<service>`; anything
else is listed under "not trusted" (`refused` in --json) with the reason.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections import defaultdict

import zenoh

from shared.bus import key, topic_of
from shared.config import ConfigError
from tools.common import (
    ReplyRefused,
    add_bus_arguments,
    ask_all,
    check_replies,
    identities,
    the_one_holder,
    tool_session,
    unreachable,
)


def snapshot(session: zenoh.Session, chair_id: str, window: float) -> dict:
    lock = threading.Lock()
    counts: dict[str, int] = defaultdict(int)
    last: dict[str, float] = {}
    nbytes: dict[str, int] = defaultdict(int)

    def on_sample(s: zenoh.Sample) -> None:
        k = str(s.key_expr)
        n = len(s.payload)
        with lock:
            counts[k] += 1
            nbytes[k] += n
            last[k] = time.monotonic()

    sub = session.declare_subscriber(key(chair_id, "**"), on_sample)
    tokens = sorted(
        str(r.ok.key_expr).rsplit("/", 1)[-1]
        for r in session.liveliness().get(key(chair_id, "alive/*"), timeout=1.0)
        if r.ok is not None
    )
    holders = identities(session, chair_id)
    # alive: a liveliness token and exactly one session holding the service's identity
    alive, refused = [], {}
    for name in tokens:
        try:
            the_one_holder(name, holders.get(name, set()))
            alive.append(name)
        except ReplyRefused as exc:
            refused[name] = str(exc)
    replies: dict[str, list[zenoh.Reply]] = defaultdict(list)
    for r in ask_all(session, key(chair_id, "stats/*"), timeout=1.0):
        if r.ok is not None:
            replies[topic_of(chair_id, str(r.ok.key_expr)).removeprefix("stats/")].append(r)
    stats = {}
    for service, rs in sorted(replies.items()):
        try:
            owner = the_one_holder(service, holders.get(service, set()))
            body = json.loads(check_replies(service, "stats", rs, owner).ok.payload.to_bytes())
        except (ReplyRefused, json.JSONDecodeError) as exc:
            refused[service] = str(exc)
            continue
        stats[service] = body
    t0 = time.monotonic()
    time.sleep(max(0.0, window - (time.monotonic() - t0)))
    sub.undeclare()
    now = time.monotonic()
    topics = {}
    with lock:
        for k, c in sorted(counts.items()):
            t = topic_of(chair_id, k)
            topics[t] = {
                "rate_hz": round(c / window, 1),
                "age_ms": round((now - last[k]) * 1e3, 1),
                "kib_s": round(nbytes[k] / window / 1024, 1),
            }
    errors = {}
    for svc, body in stats.items():
        for t, st in body.get("topics", {}).items():
            if st.get("decode_errors") or st.get("dropped_overflow") or st.get("oversized"):
                errors[f"{svc}:{t}"] = {
                    "decode_errors": st.get("decode_errors", 0),
                    "dropped_overflow": st.get("dropped_overflow", 0),
                    "oversized": st.get("oversized", 0),
                    "last_error": st.get("last_error", ""),
                }
    return {
        "chair": chair_id,
        "alive": alive,
        "refused": refused,
        "topics": topics,
        "errors": errors,
        "stats": stats,
    }


def render(snap: dict) -> str:
    lines = [
        f"chair {snap['chair']}: {len(snap['alive'])} alive: {', '.join(snap['alive']) or '-'}"
    ]
    if snap["topics"]:
        w = max(len(t) for t in snap["topics"])
        lines.append(f"  {'topic':<{w}}  {'rate Hz':>8}  {'age ms':>8}  {'KiB/s':>8}")
        for t, v in snap["topics"].items():
            lines.append(f"  {t:<{w}}  {v['rate_hz']:>8}  {v['age_ms']:>8}  {v['kib_s']:>8}")
    else:
        lines.append("  no messages on the bus")
    if snap["errors"]:
        lines.append("  decode errors / overflow / oversized:")
        for k, v in snap["errors"].items():
            lines.append(
                f"    {k}: {v['decode_errors']} undecodable or invalid, {v['dropped_overflow']}"
                f" overflowed, {v['oversized']} oversized ({v['last_error']})"
            )
    else:
        lines.append("  decode errors: none")
    refused = snap.get("refused", {})
    if refused:
        lines.append(f"  not trusted ({len(refused)}):")
        for name, why in list(refused.items())[:10]:
            lines.append(f"    {name}: {why}")
        if len(refused) > 10:
            lines.append(f"    ... and {len(refused) - 10} more")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="forcefield status", description=__doc__)
    p.add_argument(
        "--window",
        type=float,
        default=2.0,
        metavar="SECONDS",
        help="how long to listen for the rates (default: %(default)s)",
    )
    p.add_argument("--watch", action="store_true", help="repeat until Ctrl-C")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    add_bus_arguments(p)
    args = p.parse_args(argv)
    try:
        session = tool_session(args)
    except ConfigError as exc:
        print(f"forcefield status: {exc}", file=sys.stderr)
        return 2
    except zenoh.ZError as exc:
        print(f"forcefield status: {unreachable(args, exc)}", file=sys.stderr)
        return 1
    with session:
        try:
            while True:
                snap = snapshot(session, args.chair_id, args.window)
                if args.json:
                    print(json.dumps(snap))
                else:
                    print(render(snap), file=sys.stderr)
                if not args.watch:
                    break
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
