"""Sequence checks on received samples: duplicates and replays are not acted on.

Per topic and publisher (the 16-byte source id of the attachment), a sample must carry
a sequence number above the last accepted one. A new source id (a restarted publisher)
starts its own count. The table is bounded (`max_sources`, least recently seen evicted),
so a flood of made-up source ids cannot grow a service's memory; a replay also carries
an old stamp, which the staleness checks behind this one refuse. Pure: no clock, no bus.
"""

from __future__ import annotations

from collections import OrderedDict, defaultdict

from shared.messages import Envelope

MAX_SOURCES = 256


class SequenceGuard:
    def __init__(self, max_sources: int = MAX_SOURCES) -> None:
        self.max_sources = max_sources
        self._last: OrderedDict[tuple[str, bytes], int] = OrderedDict()
        self._rejected: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
        self.evicted = 0

    def accept(self, topic: str, env: Envelope) -> bool:
        k = (topic, env.source)
        last = self._last.get(k)
        if last is not None and env.seq <= last:
            self._rejected[topic]["duplicate" if env.seq == last else "out_of_order"] += 1
            return False
        self._last[k] = env.seq
        self._last.move_to_end(k)
        if len(self._last) > self.max_sources:
            self._last.popitem(last=False)
            self.evicted += 1
        return True

    def counts(self) -> dict[str, dict[str, int]]:
        out = {t: dict(c) for t, c in self._rejected.items()}
        if self.evicted:
            out["_sources_evicted"] = {"count": self.evicted}
        return out
