"""Tests of :mod:`kinematic_estimator.core.pairing`.

Scenario tests count every outcome exactly; property tests check the accounting identity and the
monotonic output over random interleavings; a small independent re-implementation of
message_filters' Python ApproximateTimeSynchronizer (two inputs) must emit the same pairs wherever
our additions cannot change the outcome.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kinematic_estimator.core.pairing import ApproximateTimePairer, Pair, PairingCounters, Rejection, Side

__all__: list[str] = []

MS = 1_000_000
R, L = Side.RIGHT, Side.LEFT


@dataclass(frozen=True)
class Msg:
    """A test message: where it came from, so pairs can be checked member by member."""

    side: Side
    stamp_ns: int
    index: int


def feed(pairer: ApproximateTimePairer[Msg], events: list[tuple[Side, int]]) -> tuple[list, list]:
    """Add (side, stamp) events in order; return all emitted pairs and all rejection reasons."""
    pairs: list[Pair[Msg]] = []
    reasons: list[str | None] = []
    for index, (side, stamp) in enumerate(events):
        emitted, reason = pairer.add(side, stamp, Msg(side, stamp, index))
        pairs += emitted
        reasons.append(reason)
    return pairs, reasons


def by_stamp(right: list[int], left: list[int], right_first: bool = True) -> list[tuple[Side, int]]:
    """Both streams merged in stamp order (ties: right first unless told otherwise)."""
    events = [(s, R) for s in right] + [(s, L) for s in left]
    events.sort(key=lambda e: (e[0], e[1] != (R if right_first else L)))
    return [(side, stamp) for stamp, side in events]


def accounted(pairer: ApproximateTimePairer) -> bool:
    """received == 2 paired + duplicate + out_of_order + late + unpaired + pending."""
    c = pairer.counters
    rejected = c.duplicate + c.out_of_order + c.late
    return c.received_right + c.received_left == 2 * c.paired + rejected + c.unpaired + sum(pairer.pending())


def assert_pair_consistent(pair: Pair[Msg], slop_ns: int) -> None:
    """Members on the right sides, stamps consistent, difference within slop."""
    assert (pair.right.side, pair.left.side) == (R, L)
    assert (pair.right.stamp_ns, pair.left.stamp_ns) == (pair.right_stamp_ns, pair.left_stamp_ns)
    assert pair.stamp_ns == max(pair.right_stamp_ns, pair.left_stamp_ns)
    assert abs(pair.right_stamp_ns - pair.left_stamp_ns) < slop_ns


# --------------------------------------------------------------------------------------------------
# Scenarios
# --------------------------------------------------------------------------------------------------


def test_exact_stamps_pair_one_to_one_in_order() -> None:
    """Equal stamps on both streams, either arriving first: one pair per stamp, in order."""
    stamps = [k * 10 * MS for k in range(20)]
    pairer: ApproximateTimePairer[Msg] = ApproximateTimePairer(queue_size=5, slop_ns=1)
    events = [e for k, s in enumerate(stamps) for e in ([(R, s), (L, s)] if k % 2 else [(L, s), (R, s)])]
    pairs, reasons = feed(pairer, events)
    assert [p.stamp_ns for p in pairs] == stamps
    assert all(p.right_stamp_ns == p.left_stamp_ns == p.stamp_ns for p in pairs)
    assert reasons == [None] * len(events)
    assert pairer.counters == PairingCounters(received_right=20, received_left=20, paired=20)
    assert pairer.pending() == (0, 0)


def test_jittered_streams_pair_completely() -> None:
    """100 Hz streams with jitter < slop / 2 each, merged by stamp: every message pairs."""
    rng = np.random.default_rng(20240611)
    slop = 4 * MS
    n = 300
    base = np.arange(n) * 10 * MS
    right = (base + rng.integers(-slop // 2 + 1, slop // 2, n)).tolist()
    left = (base + rng.integers(-slop // 2 + 1, slop // 2, n)).tolist()
    pairer: ApproximateTimePairer[Msg] = ApproximateTimePairer(queue_size=3, slop_ns=slop)
    pairs, reasons = feed(pairer, by_stamp(right, left))
    assert len(pairs) == n and set(reasons) == {None}
    assert [p.right_stamp_ns for p in pairs] == right
    assert [p.left_stamp_ns for p in pairs] == left
    for pair in pairs:
        assert_pair_consistent(pair, slop)
    assert pairer.counters.unpaired == 0 and pairer.pending() == (0, 0)


@pytest.mark.parametrize("queue_size", [3, 100])
def test_gap_leaves_other_stream_unpaired_then_resumes(queue_size: int) -> None:
    """Right misses k = 10..19: those 10 left messages end unpaired (overflow or discard), no more."""
    stamps = [k * 10 * MS for k in range(30)]
    right = [s for k, s in enumerate(stamps) if not 10 <= k < 20]
    pairer: ApproximateTimePairer[Msg] = ApproximateTimePairer(queue_size=queue_size, slop_ns=2 * MS)
    pairs, reasons = feed(pairer, by_stamp(right, stamps))
    assert [p.stamp_ns for p in pairs] == right
    assert set(reasons) == {None}
    assert pairer.counters.unpaired == 10
    assert pairer.counters.paired == 20
    assert pairer.pending() == (0, 0)
    assert accounted(pairer)


def test_slop_boundary_is_strict() -> None:
    """A difference of exactly the slop does not pair; one nanosecond less does."""
    slop = 100
    at_slop: ApproximateTimePairer[Msg] = ApproximateTimePairer(queue_size=10, slop_ns=slop)
    pairs, _ = feed(at_slop, [(R, 1000), (L, 1000 + slop)])
    assert pairs == [] and at_slop.pending() == (1, 1)
    below: ApproximateTimePairer[Msg] = ApproximateTimePairer(queue_size=10, slop_ns=slop)
    pairs, _ = feed(below, [(L, 1000 + slop - 1), (R, 1000)])
    assert [(p.right_stamp_ns, p.left_stamp_ns, p.stamp_ns) for p in pairs] == [(1000, 1099, 1099)]


def test_zero_slop_pairs_nothing() -> None:
    """As in message_filters, slop 0 never pairs (the difference must be < slop)."""
    pairer: ApproximateTimePairer[Msg] = ApproximateTimePairer(queue_size=10, slop_ns=0)
    pairs, _ = feed(pairer, [(R, 5), (L, 5)])
    assert pairs == [] and pairer.pending() == (1, 1)


def test_nearest_candidate_wins_and_ties_go_to_the_earlier() -> None:
    """The queued message nearest the newcomer is chosen; on a tie, the one queued first (older)."""
    pairer: ApproximateTimePairer[Msg] = ApproximateTimePairer(queue_size=10, slop_ns=50)
    pairs, _ = feed(pairer, [(L, 90), (L, 120), (L, 135), (R, 128)])
    assert [(p.right_stamp_ns, p.left_stamp_ns) for p in pairs] == [(128, 135)]
    tie: ApproximateTimePairer[Msg] = ApproximateTimePairer(queue_size=10, slop_ns=50)
    pairs, _ = feed(tie, [(L, 90), (L, 110), (R, 100)])
    assert [(p.right_stamp_ns, p.left_stamp_ns) for p in pairs] == [(100, 90)]
    assert tie.pending() == (0, 1)  # left 110 is newer than the pair (100): still pairable


def test_duplicates_are_rejected_and_counted() -> None:
    """Same stamp as a queued, the newest or the last emitted one on that stream: duplicate."""
    pairer: ApproximateTimePairer[Msg] = ApproximateTimePairer(queue_size=10, slop_ns=5)
    events = [(R, 10), (R, 10), (L, 10), (L, 10), (R, 10), (R, 20), (L, 30), (L, 30), (R, 20), (R, 10)]
    pairs, reasons = feed(pairer, events)
    assert [(p.right_stamp_ns, p.left_stamp_ns) for p in pairs] == [(10, 10)]
    dup = Rejection.DUPLICATE
    assert reasons == [None, dup, None, dup, dup, None, None, dup, dup, dup]
    assert pairer.counters.duplicate == 6 and pairer.counters.paired == 1
    assert pairer.pending() == (1, 1)  # right 20 and left 30: 10 apart, slop 5
    assert accounted(pairer)


def test_out_of_order_is_rejected_and_counted() -> None:
    """Older than the newest accepted message on the same stream: out_of_order, never queued."""
    pairer: ApproximateTimePairer[Msg] = ApproximateTimePairer(queue_size=10, slop_ns=5)
    pairs, reasons = feed(pairer, [(R, 20), (R, 15), (L, 14), (R, 19), (L, 21)])
    assert reasons == [None, Rejection.OUT_OF_ORDER, None, Rejection.OUT_OF_ORDER, None]
    assert [(p.right_stamp_ns, p.left_stamp_ns) for p in pairs] == [(20, 21)]
    assert pairer.counters.out_of_order == 2
    assert pairer.counters.unpaired == 1  # left 14 (too far from right 20, older than the pair)
    assert accounted(pairer)


def test_repeat_of_an_older_emitted_stamp_is_out_of_order() -> None:
    """Only the last pair's stamps are remembered: a repeat of an earlier one is out_of_order."""
    pairer: ApproximateTimePairer[Msg] = ApproximateTimePairer(queue_size=10, slop_ns=5)
    pairs, reasons = feed(pairer, [(R, 10), (L, 10), (R, 20), (L, 20), (R, 10), (L, 20)])
    assert len(pairs) == 2
    assert reasons[4:] == [Rejection.OUT_OF_ORDER, Rejection.DUPLICATE]
    assert (pairer.counters.out_of_order, pairer.counters.duplicate) == (1, 1)


def test_late_is_rejected_and_counted() -> None:
    """Not older than its stream's newest, but not newer than the last pair's stamp: late."""
    pairer: ApproximateTimePairer[Msg] = ApproximateTimePairer(queue_size=10, slop_ns=5)
    pairs, reasons = feed(pairer, [(R, 20), (L, 22), (R, 21), (R, 22), (R, 23), (L, 23)])
    assert reasons == [None, None, Rejection.LATE, Rejection.LATE, None, None]
    assert [p.stamp_ns for p in pairs] == [22, 23]
    assert pairer.counters.late == 2
    assert pairer.counters.as_dict() == {
        "received_right": 4,
        "received_left": 2,
        "paired": 2,
        "duplicate": 0,
        "out_of_order": 0,
        "late": 2,
        "unpaired": 0,
    }


def test_queue_overflow_drops_oldest_and_counts() -> None:
    """queue_size 3: five lonely right messages leave the newest three, two counted unpaired."""
    pairer: ApproximateTimePairer[Msg] = ApproximateTimePairer(queue_size=3, slop_ns=5)
    feed(pairer, [(R, k * 100) for k in range(5)])
    assert pairer.pending() == (3, 0)
    assert pairer.counters.unpaired == 2
    pairs, _ = feed(pairer, [(L, 101), (L, 201)])
    assert [p.right_stamp_ns for p in pairs] == [200]  # right 100 was dropped, left 101 is lonely
    assert pairer.counters.unpaired == 3 and pairer.pending() == (2, 0)  # right 300, 400 remain
    assert accounted(pairer)


def test_reset_clears_queues_and_stamps_but_keeps_counters() -> None:
    """After a time jump back, reset() lets old stamps in again; cleared messages count unpaired."""
    pairer: ApproximateTimePairer[Msg] = ApproximateTimePairer(queue_size=5, slop_ns=5)
    feed(pairer, [(R, 100), (L, 100), (R, 200)])
    assert pairer.add(L, 50, Msg(L, 50, 9))[1] == Rejection.OUT_OF_ORDER
    assert pairer.add(R, 150, Msg(R, 150, 9))[1] == Rejection.OUT_OF_ORDER
    pairer.reset()
    assert pairer.pending() == (0, 0)
    assert pairer.counters.unpaired == 1 and pairer.counters.paired == 1
    pairs, reasons = feed(pairer, [(L, 50), (R, 100), (R, 52)])
    assert reasons == [None, None, Rejection.OUT_OF_ORDER]
    pairs, _ = feed(pairer, [(L, 100)])
    assert [p.stamp_ns for p in pairs] == [100]
    assert pairer.counters.unpaired == 2  # left 50 discarded by the pair at 100
    assert accounted(pairer)


def test_set_params_validates_and_shrinks() -> None:
    """set_params refuses bad values untouched; a smaller queue drops (and counts) the oldest."""
    pairer: ApproximateTimePairer[Msg] = ApproximateTimePairer(queue_size=5, slop_ns=5)
    feed(pairer, [(R, k) for k in range(0, 50, 10)])
    with pytest.raises(ValueError, match="queue_size"):
        pairer.set_params(0, 5)
    with pytest.raises(ValueError, match="slop_ns"):
        pairer.set_params(2, -1)
    assert (pairer.queue_size, pairer.slop_ns, pairer.pending()) == (5, 5, (5, 0))
    pairer.set_params(2, 20)
    assert (pairer.queue_size, pairer.slop_ns, pairer.pending()) == (2, 20, (2, 0))
    assert pairer.counters.unpaired == 3
    pairs, _ = feed(pairer, [(L, 25)])
    assert [(p.right_stamp_ns, p.left_stamp_ns) for p in pairs] == [(30, 25)]


@pytest.mark.parametrize(
    ("queue_size", "slop_ns", "field"),
    [
        (0, 1, "queue_size"),
        (-3, 1, "queue_size"),
        (2.5, 1, "queue_size"),
        (True, 1, "queue_size"),
        (1, -1, "slop_ns"),
        (1, 0.5, "slop_ns"),
        (1, None, "slop_ns"),
    ],
)
def test_constructor_validates(queue_size: object, slop_ns: object, field: str) -> None:
    """queue_size >= 1 and slop_ns >= 0 integers, else ValueError naming the field."""
    with pytest.raises(ValueError, match=field):
        ApproximateTimePairer(queue_size, slop_ns)  # type: ignore[arg-type]


def test_unknown_side_is_refused() -> None:
    """Only Side.RIGHT / Side.LEFT (or 0 / 1) are streams."""
    pairer: ApproximateTimePairer[int] = ApproximateTimePairer(queue_size=1, slop_ns=1)
    with pytest.raises(ValueError):
        pairer.add(2, 0, 0)  # type: ignore[arg-type]
    assert pairer.add(1, 0, 0) == ([], None) and pairer.pending() == (0, 1)


# --------------------------------------------------------------------------------------------------
# Properties over random interleavings
# --------------------------------------------------------------------------------------------------

events_strategy = st.lists(st.tuples(st.sampled_from([R, L]), st.integers(0, 60)), max_size=80)


@settings(max_examples=150, deadline=None)
@given(events_strategy, st.integers(1, 6), st.integers(0, 12))
def test_every_message_accounted_and_output_monotonic(events: list, queue_size: int, slop: int) -> None:
    """Arbitrary arrivals (duplicates, disorder, lateness): accounting holds after every message,
    pair stamps and each stream's member stamps strictly increase, no message is emitted twice."""
    pairer: ApproximateTimePairer[Msg] = ApproximateTimePairer(queue_size, slop)
    pairs: list[Pair[Msg]] = []
    for index, (side, stamp) in enumerate(events):
        emitted, reason = pairer.add(side, stamp, Msg(side, stamp, index))
        assert len(emitted) <= 1 and (reason is None or not emitted)
        pairs += emitted
        assert accounted(pairer)
    for pair in pairs:
        assert_pair_consistent(pair, slop)
    for attr in ("stamp_ns", "right_stamp_ns", "left_stamp_ns"):
        stamps = [getattr(p, attr) for p in pairs]
        assert all(a < b for a, b in itertools.pairwise(stamps)), attr
    members = [m.index for p in pairs for m in (p.right, p.left)]
    assert len(members) == len(set(members))
    c = pairer.counters
    assert (c.received_right, c.received_left) == (
        sum(side == R for side, _ in events),
        sum(side == L for side, _ in events),
    )
    assert c.paired == len(pairs)


# --------------------------------------------------------------------------------------------------
# Independent reference: message_filters' Python ApproximateTimeSynchronizer, two inputs
# --------------------------------------------------------------------------------------------------


class ReferenceSynchronizer:
    """message_filters' algorithm as documented: store, trim oldest, try candidates nearest first."""

    def __init__(self, queue_size: int, slop: int) -> None:
        """Two empty queues {stamp: msg}."""
        self.queues: list[dict[int, Msg]] = [{}, {}]
        self.queue_size, self.slop = queue_size, slop
        self.out: list[tuple[int, int]] = []

    def add(self, msg: Msg) -> None:
        """Process one message the way ApproximateTimeSynchronizer.add does."""
        mine, other = self.queues[msg.side], self.queues[1 - msg.side]
        mine[msg.stamp_ns] = msg
        while len(mine) > self.queue_size:
            del mine[min(mine)]
        candidates = [(s, abs(s - msg.stamp_ns)) for s in other if abs(s - msg.stamp_ns) <= self.slop]
        for stamp, _ in sorted(candidates, key=lambda c: c[1]):
            vv = [msg.stamp_ns, stamp] if msg.side == R else [stamp, msg.stamp_ns]
            if max(vv) - min(vv) < self.slop and all(t in q for q, t in zip(self.queues, vv, strict=True)):
                self.out.append((vv[0], vv[1]))
                for q, t in zip(self.queues, vv, strict=True):
                    del q[t]
                break


@st.composite
def clean_streams(draw: st.DrawFn) -> tuple[list[tuple[Side, int]], int, int]:
    """Monotonic, duplicate-free streams on a grid where our additions cannot change the pairs.

    Grid spacing 8 slop; at each grid point each stream may be present, jittered by less than
    slop / 2; arrival = stamp + latency < 2 slop, so nothing arrives after a later pair and every
    stamp is nearer its own grid point's partner than anything else.
    """
    slop = draw(st.integers(4, 40))
    n = draw(st.integers(0, 30))
    events = []
    for k in range(n):
        for side in (R, L):
            if draw(st.booleans()) or draw(st.booleans()):
                stamp = 8 * slop * k + draw(st.integers(-(slop - 1) // 2, (slop - 1) // 2))
                events.append((stamp + draw(st.integers(0, 2 * slop - 1)), stamp, side))
    events.sort()
    return [(side, stamp) for _, stamp, side in events], draw(st.integers(1, 4)), slop


@settings(max_examples=150, deadline=None)
@given(clean_streams())
def test_same_pairs_as_message_filters_reference(case: tuple[list, int, int]) -> None:
    """Where our additions don't trigger a different outcome, the pairs equal message_filters'."""
    events, queue_size, slop = case
    reference = ReferenceSynchronizer(queue_size, slop)
    pairer: ApproximateTimePairer[Msg] = ApproximateTimePairer(queue_size, slop)
    pairs, reasons = feed(pairer, events)
    for index, (side, stamp) in enumerate(events):
        reference.add(Msg(side, stamp, index))
    assert [(p.right_stamp_ns, p.left_stamp_ns) for p in pairs] == reference.out
    assert set(reasons) <= {None}


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.integers(0, 400), unique=True, max_size=25).map(sorted),
    st.lists(st.integers(0, 400), unique=True, max_size=25).map(sorted),
    st.integers(1, 30),
)
def test_same_pairs_as_reference_on_stamp_ordered_arrivals(right: list, left: list, slop: int) -> None:
    """Arbitrary monotonic streams arriving in stamp order, queues large enough to never overflow.

    Our additions change the outcome only if the reference pairs a message we refused as late or
    discarded as unpaired; the latter always makes the reference's output go back in time on that
    stream. So: no late message and a monotonic reference output => the very same pairs.
    """
    events = by_stamp(right, left)
    reference = ReferenceSynchronizer(100, slop)
    pairer: ApproximateTimePairer[Msg] = ApproximateTimePairer(100, slop)
    pairs, _ = feed(pairer, events)
    for index, (side, stamp) in enumerate(events):
        reference.add(Msg(side, stamp, index))
    ours = [(p.right_stamp_ns, p.left_stamp_ns) for p in pairs]
    ref_monotonic = all(a[0] < b[0] and a[1] < b[1] and max(a) < max(b) for a, b in itertools.pairwise(reference.out))
    if ref_monotonic and pairer.counters.late == 0:
        assert ours == reference.out
