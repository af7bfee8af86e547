"""Tests of cdpm_fk.ros.pairing (pure Python, no rclpy)."""

import numpy as np
import pytest

from cdpm_fk.ros.pairing import ApproximatePairer

MS = 1_000_000


def feed(pairer, events):
    """Feed ``(stream, stamp_ns)`` events; return the emitted pairs' member stamps."""
    out = []
    for stream, t in events:
        pair = pairer.add(stream, t, (stream, t))
        if pair is not None:
            assert pair[1] == (0, pair[3]) and pair[2] == (1, pair[4])
            assert pair.stamp_ns == max(pair[3], pair[4])
            out.append((pair[3], pair[4]))
    return out


@pytest.mark.parametrize('skew_ms, slop_ms, expect_pairs', [
    (0.0, 0.5, 100),     # identical stamps
    (0.3, 0.5, 100),     # skewed within the slop
    (0.5, 0.5, 100),     # slop is inclusive
    (-0.4, 0.5, 100),    # the other stream first in time
    (0.6, 0.25, 0),      # 0.6 ms and 0.4 ms from either neighbour: nothing pairs
    (0.6, 0.5, 99),      # pairs with the next sample (0.4 ms), as message_filters would
])
def test_two_streams_at_1khz(skew_ms, slop_ms, expect_pairs):
    p = ApproximatePairer(round(slop_ms * MS))
    events = []
    for k in range(100):
        events += [(0, k * MS + 10 * MS), (1, round((k + skew_ms) * MS) + 10 * MS)]
    pairs = feed(p, events)
    assert len(pairs) == expect_pairs == p.pairs_formed
    for a, b in pairs:
        assert abs(a - b) <= slop_ms * MS
    if expect_pairs == 0:
        assert sum(p.dropped) >= 190      # orphans dropped, queues stay short
        assert p.queued(0) + p.queued(1) <= 2
    else:   # every item is paired, dropped or still queued
        assert sum(p.dropped) + p.queued(0) + p.queued(1) == 2 * (100 - expect_pairs)


def test_lost_message_drops_the_orphan_instead_of_mispairing():
    p = ApproximatePairer(round(0.5 * MS))
    events = []
    for k in range(1, 11):
        events.append((0, k * MS))
        if k != 5:
            events.append((1, k * MS))
    pairs = feed(p, events)
    assert [a for a, _ in pairs] == [k * MS for k in range(1, 11) if k != 5]
    assert all(a == b for a, b in pairs)
    assert p.dropped == [1, 0]


def test_closest_partner_wins_and_older_ones_are_dropped():
    p = ApproximatePairer(5 * MS)
    feed(p, [(1, 1 * MS), (1, 2 * MS), (1, 3 * MS)])
    pairs = feed(p, [(0, round(2.2 * MS))])
    assert pairs == [(round(2.2 * MS), 2 * MS)]
    assert p.dropped == [0, 1]            # 1 ms can only form an older pair
    assert p.queued(1) == 1               # 3 ms may still pair with a later stream-0 item


def test_emitted_stamps_increase_for_jittered_interleaving():
    rng = np.random.default_rng(7)
    p = ApproximatePairer(round(0.5 * MS))
    events = []
    for k in range(2000):
        for s in (0, 1):
            if rng.random() > 0.05:         # 5 % loss on each stream
                jitter_ns = int(rng.integers(0, 200_000))
                events.append((rng.random() + k + 0.1 * s, s, k * MS + jitter_ns))
    events.sort()
    pairs = feed(p, [(s, t) for _, s, t in events])
    stamps = [max(a, b) for a, b in pairs]
    assert np.all(np.diff(stamps) > 0)
    assert all(abs(a - b) <= 0.5 * MS for a, b in pairs)
    n0 = sum(1 for _, s, _ in events if s == 0)
    n1 = len(events) - n0
    assert len(pairs) > 0.85 * 2000
    # every item is paired, dropped, or still queued
    assert len(pairs) + p.dropped[0] + p.queued(0) == n0
    assert len(pairs) + p.dropped[1] + p.queued(1) == n1


def test_queue_size_bounds_unpaired_items():
    p = ApproximatePairer(MS, queue_size=3)
    feed(p, [(0, k * MS) for k in range(1, 11)])
    assert p.queued(0) == 3 and p.dropped[0] == 7


def test_out_of_order_and_reset():
    p = ApproximatePairer(MS)
    p.add(0, 5 * MS, None)
    with pytest.raises(ValueError, match='not newer'):
        p.add(0, 5 * MS, None)
    p.reset()
    assert p.dropped == [1, 0] and p.queued(0) == 0
    assert p.add(0, 1 * MS, 'a') is None      # older than before the reset: accepted
    assert p.add(1, 1 * MS, 'b')[1:3] == ('a', 'b')


@pytest.mark.parametrize('kwargs, match', [
    (dict(slop_ns=-1), 'slop_ns'),
    (dict(slop_ns=1, queue_size=0), 'queue_size'),
])
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ApproximatePairer(**kwargs)
