"""``cdpm_fk.ros.integrity_alarm``: the WARN policy of the fusion node (pure Python)."""

import numpy as np
import pytest

from cdpm_fk.ros.integrity_alarm import binomial_tail, IntegrityAlarm


@pytest.mark.parametrize('k, n, p', [(0, 10, 0.1), (1, 10, 0.5), (9, 1000, 1e-3),
                                     (3, 5, 0.2), (40, 1000, 1e-3), (11, 10, 0.3)])
def test_binomial_tail_matches_scipy(k, n, p):
    stats = pytest.importorskip('scipy.stats')
    assert binomial_tail(k, n, p) == pytest.approx(stats.binom.sf(k - 1, n, p), rel=1e-9,
                                                   abs=1e-300)


def test_healthy_events_at_the_false_alarm_rate_never_alarm():
    # 5 minutes at 200 Hz, 10 seeds: events at exactly the nominal rate 1e-3
    for seed in range(10):
        rng = np.random.default_rng(seed)
        alarm = IntegrityAlarm(1e-3)
        flagged = rng.random(60_000) < 1e-3
        names = rng.integers(0, 6, 60_000)
        for f, i in zip(flagged, names):
            alarm.update('excluded' if f else 'ok', [f'm{i}'] if f else [])
        assert flagged.sum() > 30
        assert alarm.alarms == 0 and not alarm.active()


def test_one_measurement_excluded_three_times_in_a_row_alarms_at_the_third():
    alarm = IntegrityAlarm(1e-3)
    for _ in range(500):
        assert alarm.update('ok') is None
    assert alarm.update('excluded', ['cable_2 angle']) is None
    assert alarm.update('excluded', ['cable_2 angle']) is None
    reason = alarm.update('excluded', ['cable_2 angle'])
    assert reason.startswith('cable_2 angle excluded as a gross fault in 3 consecutive')
    assert alarm.active()


def test_different_measurements_in_a_row_are_not_persistent():
    alarm = IntegrityAlarm(1e-3, window=100_000)
    for _ in range(100_000):
        alarm.update('ok')
    assert alarm.update('excluded', ['a']) is None
    assert alarm.update('excluded', ['b']) is None
    assert alarm.update('excluded', ['c']) is None


def test_a_rate_beyond_the_false_alarm_rate_alarms_then_clears():
    alarm = IntegrityAlarm(1e-3, window=1000)
    reasons = []
    for k in range(1000):
        status = 'inconsistent' if k % 50 == 0 else 'ok'      # 2 %: 20x the nominal rate
        r = alarm.update(status)
        if r:
            reasons.append((k, r))
    assert reasons and reasons[0][0] < 600 and 'estimates failed' in reasons[0][1]
    for _ in range(1000):
        alarm.update('ok')
    assert not alarm.active()


@pytest.mark.parametrize('kwargs', [{'false_alarm_rate': 0.0}, {'false_alarm_rate': 1.0},
                                    {'window': 0}, {'persistent': 0}, {'p_value': 1.0}])
def test_bad_settings_are_refused(kwargs):
    with pytest.raises(ValueError):
        IntegrityAlarm(**kwargs)
