r"""
When the estimator's integrity events deserve a WARN (pure Python, no rclpy).

The core's fault detection flags an estimate (``excluded``: one measurement
dropped as a gross fault; ``inconsistent``: the chi-square test failed, the
covariance inflated) at its false-alarm rate ``alpha`` (1e-3) even when every
sensor is healthy: at 200 Hz that is an event every 5 s.  A single event is
therefore not news (DEBUG); :class:`IntegrityAlarm` raises an alarm only when

* **the rate is too high**: over the last ``window`` estimates, ``k`` events are
  improbable for a healthy system, the binomial tail
  :math:`P(X \ge k),\ X \sim \mathrm{B}(n, \alpha)` is below ``p_value``
  (1e-6: about 10 events in 1000 estimates at alpha = 1e-3); or
* **one measurement keeps failing**: the same measurement excluded in
  ``persistent`` (3) consecutive estimates (a healthy one: probability about
  ``(alpha / m)^3``).

A stuck or slack sensor that the estimator excludes trips the second rule within
three samples (15 ms at 200 Hz) and a spiking one the first within a few spikes;
a fault-free run at the nominal false-alarm rate trips neither (expected false
alarms per event tested: below ``p_value``).
"""

from collections import deque
import math

__all__ = ['IntegrityAlarm', 'binomial_tail']


_NONE = frozenset()


def binomial_tail(k, n, p):
    r"""
    :math:`P(X \ge k)` for :math:`X \sim \mathrm{B}(n, p)` (exact sum, log-space terms).

    Examples
    --------
    >>> round(binomial_tail(1, 10, 0.5), 6)
    0.999023

    """
    if k <= 0:
        return 1.0
    if k > n:
        return 0.0
    if p <= 0.0:
        return 0.0
    if p >= 1.0:
        return 1.0
    lp, lq = math.log(p), math.log1p(-p)
    total = 0.0
    for j in range(k, n + 1):
        term = math.exp(math.lgamma(n + 1) - math.lgamma(j + 1) - math.lgamma(n - j + 1)
                        + j * lp + (n - j) * lq)
        total += term
        if term < 1e-18 * total:      # the terms decrease quickly beyond the mean
            break
    return min(total, 1.0)


class IntegrityAlarm:
    """
    Sliding-window test of integrity events against the false-alarm rate.

    Parameters
    ----------
    false_alarm_rate : float
        Probability that a healthy estimate is flagged (the core's ``alpha``).
    window : int
        Estimates in the sliding window of the rate test.
    p_value : float
        Binomial tail below which the rate is an alarm.
    persistent : int
        Consecutive exclusions of one measurement that are an alarm.

    Attributes
    ----------
    events : int
        Events in the window now.
    estimates : int
        Estimates in the window now (at most ``window``).
    alarms : int
        Times :meth:`update` returned a reason (monotonic).

    """

    def __init__(self, false_alarm_rate=1e-3, *, window=1000, p_value=1e-6, persistent=3):
        false_alarm_rate = float(false_alarm_rate)
        if not 0.0 < false_alarm_rate < 1.0:
            raise ValueError(f'false_alarm_rate must be in (0, 1), got {false_alarm_rate!r}')
        if window < 1 or persistent < 1 or not 0.0 < p_value < 1.0:
            raise ValueError('window and persistent must be >= 1, p_value in (0, 1)')
        self.alpha = float(false_alarm_rate)
        self.window = int(window)
        self.p_value = float(p_value)
        self.persistent = int(persistent)
        self._flags = deque()
        self.events = 0
        self._run_names = frozenset()
        self._run = 0
        self.alarms = 0

    @property
    def estimates(self) -> int:
        """Estimates in the window."""
        return len(self._flags)

    def tail(self) -> float:
        """Binomial tail of the events in the window now (1.0 with none)."""
        return binomial_tail(self.events, len(self._flags), self.alpha)

    def active(self) -> bool:
        """Whether the window's rate or a persistent exclusion is an alarm now."""
        if self._run >= self.persistent:
            return True
        return self.events > 0 and self.tail() < self.p_value

    def update(self, status, excluded=()):
        """
        Take in one estimate's status and the names of its excluded measurements.

        Returns
        -------
        str or None
            Why this estimate raises the alarm (one line), else None.

        """
        flagged = status in ('excluded', 'inconsistent')
        flags = self._flags
        flags.append(flagged)
        self.events += flagged
        if len(flags) > self.window:
            self.events -= flags.popleft()
        if not flagged and not self._run:    # the usual estimate: no run to keep or start
            self._run_names = _NONE
            return None
        names = frozenset(excluded) if status == 'excluded' else _NONE
        common = names & self._run_names if self._run else names
        self._run = self._run + 1 if common else (1 if names else 0)
        self._run_names = common if common else names
        if not flagged:
            return None
        reason = None
        if self._run >= self.persistent:
            reason = (f'{", ".join(sorted(self._run_names))} excluded as a gross fault in '
                      f'{self._run} consecutive estimates')
        else:
            tail = self.tail()
            if tail < self.p_value:
                n = len(self._flags)
                reason = (f'{self.events} of the last {n} estimates failed the integrity '
                          f'test (expected {self.alpha * n:.2g} at the false-alarm rate '
                          f'{self.alpha:g}; p = {tail:.1e})')
        if reason is not None:
            self.alarms += 1
        return reason

    def reset(self):
        """Forget the window and the run (e.g. after a reset of the node)."""
        self._flags.clear()
        self.events = 0
        self._run = 0
        self._run_names = frozenset()
