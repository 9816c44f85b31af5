"""Sequence checks on received samples: duplicates and replays are not acted on.

Per topic and publisher (the 16-byte source id of the attachment), a sample must carry
a sequence number above the last accepted one. A new source id (a restarted publisher)
starts its own count. Pure: no clock, no bus.
"""

from __future__ import annotations

from collections import defaultdict

from shared.messages import Envelope


class SequenceGuard:
    def __init__(self) -> None:
        self._last: dict[tuple[str, bytes], int] = {}
        self._rejected: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))

    def accept(self, topic: str, env: Envelope) -> bool:
        k = (topic, env.source)
        last = self._last.get(k)
        if last is not None and env.seq <= last:
            self._rejected[topic]["duplicate" if env.seq == last else "out_of_order"] += 1
            return False
        self._last[k] = env.seq
        return True

    def counts(self) -> dict[str, dict[str, int]]:
        return {t: dict(c) for t, c in self._rejected.items()}
