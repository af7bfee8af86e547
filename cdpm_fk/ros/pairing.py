"""
Approximate-time pairing of two measurement streams (pure Python, no rclpy).

The fusion node receives cable lengths and cable angles on two topics.
:class:`ApproximatePairer` pairs them the way message_filters'
``ApproximateTimeSynchronizer`` (Python implementation) does, made explicit and
deterministic for two streams:

1. Each stream is expected in stamp order; the caller rejects a message that is
   not newer than the previous one of its stream (``out_of_order``).
2. When a message with stamp ``t`` arrives on stream ``s``, the queued message of
   the other stream whose stamp is closest to ``t`` with ``|dt| <= slop_ns`` is
   its partner (ties: the older one).  The pair is emitted at once, stamped
   with the later of the two stamps.
3. After a pair is emitted, every queued message older than its members is
   dropped (it could only form a pair older than one already emitted), so the
   emitted stamps strictly increase.
4. Without a partner the message is queued.  A queued message is dropped when
   it can no longer pair: the other stream has moved past it by more than
   ``slop_ns`` (streams are ordered, so no later message can come close
   enough), or its queue holds more than ``queue_size`` messages (oldest first).

Every dropped message is counted per stream in :attr:`dropped`.  With the slop
below half the sample period (0.5 ms at 1 kHz) a lost message never causes a
mispairing: its orphan partner is dropped instead.
"""

from collections import deque

__all__ = ['ApproximatePairer', 'Pair']


class Pair(tuple):
    """An emitted pair ``(stamp_ns, item_0, item_1, stamp_0_ns, stamp_1_ns)``."""

    __slots__ = ()

    @property
    def stamp_ns(self) -> int:
        """Stamp of the pair [ns]: the later of its two members."""
        return self[0]


class ApproximatePairer:
    """
    Pair two ordered streams of stamped items within a tolerance.

    Parameters
    ----------
    slop_ns : int [ns]
        Largest stamp difference of a pair, inclusive (>= 0).
    queue_size : int
        Largest number of unpaired items kept per stream (>= 1).

    Attributes
    ----------
    pairs_formed : int
        Pairs emitted since construction or :meth:`reset`.
    dropped : list of int, length 2
        Items per stream dropped without a partner.

    """

    def __init__(self, slop_ns, *, queue_size=10):
        if slop_ns < 0:
            raise ValueError(f'slop_ns must be >= 0, got {slop_ns!r}')
        if queue_size < 1:
            raise ValueError(f'queue_size must be >= 1, got {queue_size!r}')
        self.slop_ns = int(slop_ns)
        self.queue_size = int(queue_size)
        self._queues = (deque(), deque())
        self._newest = [None, None]
        self.pairs_formed = 0
        self.dropped = [0, 0]

    def reset(self):
        """Forget all queued items and stream positions (counters are kept)."""
        for s in (0, 1):
            self.dropped[s] += len(self._queues[s])
            self._queues[s].clear()
        self._newest = [None, None]

    def queued(self, stream) -> int:
        """Count the items of ``stream`` waiting for a partner."""
        return len(self._queues[stream])

    def add(self, stream, stamp_ns, item):
        """
        Offer an item of ``stream`` (0 or 1) with stamp ``stamp_ns`` [ns].

        Returns
        -------
        Pair or None
            The pair this item completes, ``(stamp_ns, item_0, item_1, stamp_0_ns,
            stamp_1_ns)`` in stream order, or None if it was queued.

        Raises
        ------
        ValueError
            If ``stamp_ns`` is not newer than the previous item of the stream.

        """
        newest = self._newest
        previous = newest[stream]
        if previous is not None and stamp_ns <= previous:
            raise ValueError(f'stream {stream}: stamp {stamp_ns} ns is not newer than '
                             f'the previous one ({previous} ns)')
        newest[stream] = stamp_ns
        other = 1 - stream
        mine, theirs = self._queues[stream], self._queues[other]
        best = None
        if theirs:
            slop = self.slop_ns
            # the other stream's items older than stamp - slop can never pair any more
            limit = stamp_ns - slop
            while theirs and theirs[0][0] < limit:
                theirs.popleft()
                self.dropped[other] += 1
            best_dt = None
            for j, (t, _) in enumerate(theirs):
                dt = abs(t - stamp_ns)
                if dt <= slop and (best_dt is None or dt < best_dt):
                    best, best_dt = j, dt
                elif t > stamp_ns:
                    break   # sorted: later items are only farther away
        if best is None:
            mine.append((stamp_ns, item))
            if len(mine) > self.queue_size:
                mine.popleft()
                self.dropped[stream] += 1
            return None
        for _ in range(best):   # older than the partner: cannot pair any more
            theirs.popleft()
            self.dropped[other] += 1
        t_other, item_other = theirs.popleft()
        if mine:
            self.dropped[stream] += len(mine)   # all older than this item
            mine.clear()
        self.pairs_formed += 1
        stamp = stamp_ns if stamp_ns > t_other else t_other
        if stream == 0:
            return Pair((stamp, item, item_other, stamp_ns, t_other))
        return Pair((stamp, item_other, item, t_other, stamp_ns))
