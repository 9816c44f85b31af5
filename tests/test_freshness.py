"""The sequence guard: duplicates and replays refused per publisher, memory bounded."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from shared.freshness import SequenceGuard
from shared.messages import Envelope

A, B = b"a" * 16, b"b" * 16


def test_duplicates_and_old_numbers_are_refused_per_publisher() -> None:
    g = SequenceGuard()
    assert g.accept("joystick", Envelope(1, 0, A))
    assert g.accept("joystick", Envelope(2, 0, A))
    assert not g.accept("joystick", Envelope(2, 0, A))
    assert not g.accept("joystick", Envelope(1, 0, A))
    assert g.accept("joystick", Envelope(1, 0, B)), "a restarted publisher counts afresh"
    assert g.accept("sensors/scan", Envelope(1, 0, A)), "each topic counts on its own"
    assert g.counts() == {"joystick": {"duplicate": 1, "out_of_order": 1}}


@settings(max_examples=50, deadline=None)
@given(st.lists(st.binary(min_size=16, max_size=16), min_size=1, max_size=600))
def test_a_flood_of_source_ids_never_grows_the_table_past_its_bound(ids: list[bytes]) -> None:
    g = SequenceGuard(max_sources=64)
    for i, src in enumerate(ids):
        g.accept("motor/command", Envelope(i + 1, 0, src))
    assert len(g._last) <= 64


def test_the_newest_publisher_is_kept_when_the_table_is_full() -> None:
    g = SequenceGuard(max_sources=4)
    assert g.accept("arbiter/command", Envelope(10, 0, A))
    for i in range(3):
        g.accept("arbiter/command", Envelope(1, 0, bytes([i]) * 16))
        assert g.accept("arbiter/command", Envelope(11 + i, 0, A))  # A stays the most recent
    assert not g.accept("arbiter/command", Envelope(5, 0, A)), "A's count survived the flood"
