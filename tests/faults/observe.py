"""`python -m tests.faults.observe`: an observer in another network namespace.

Subscribes to the watched topics of one chair and writes every sample it sees as one JSON
line (`harness.Seen`) to `--out`, flushed every 50 ms, until SIGTERM. The test process
cannot open a session inside a namespace, so it runs this there and reads the file.
"""

from __future__ import annotations

import argparse
import signal
import threading

import zenoh

from tests.faults.harness import WATCHED, Observer, dump_row
from tests.faults.secure import session_config


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--chair-id", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--user")
    p.add_argument("--password")
    a = p.parse_args()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    session = zenoh.open(session_config(a.connect, a.user, a.password))
    obs = Observer(session, a.chair_id, WATCHED)
    written = 0
    with open(a.out, "w") as f:
        while not stop.is_set():
            stop.wait(0.05)
            rows = obs.snapshot()
            for r in rows[written:]:
                f.write(dump_row(r) + "\n")
            written = len(rows)
            f.flush()
    obs.close()
    session.close()


if __name__ == "__main__":
    main()
