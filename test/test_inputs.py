"""
Input validation of ``estimate`` (issue 13 item 6): :func:`cdpm_fk.core.inputs.prepare_inputs`.

Every bad input gives a ``ValueError`` that starts with the argument's name;
every valid input comes out exactly as the estimators' own ``_prepare`` makes
it today.  Also the Cramer-Rao bound with a platform point on an anchor (NaN,
not ``LinAlgError``).
"""

from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

import reference_numpy

from cdpm_fk import cramer_rao_bound, fisher_information, Geometry
from cdpm_fk.core import estimators
from cdpm_fk.core.inputs import Inputs, METHODS, prepare_inputs

CONFIG = Path(__file__).resolve().parent.parent / 'config'
G3 = Geometry.from_yaml(CONFIG / 'default_robot.yaml')
G4 = Geometry.from_yaml(CONFIG / 'four_cable_robot.yaml')
L4, T4 = (v.tolist() for v in G4.inverse_kinematics([1.5, 1.0, 0.2]))
M4 = [L4, L4]       # a (2, 4) batch


def _masked_stddev():
    return np.ma.masked_array([0.01] * 4, mask=[0, 1, 0, 0])


# (id, keyword arguments, regex the ValueError message must match)
BAD = [
    # lengths / angles: types
    ('lengths_string', dict(lengths='1 2 3 4'), r'^lengths: expected real numbers, got a str'),
    ('lengths_bytes', dict(lengths=b'1234'), r'^lengths: expected real numbers, got a str'),
    ('lengths_list_of_strings', dict(lengths=['1', '2', '3', '4']),
     r'^lengths: expected real numbers, got strings'),
    ('lengths_mixed_string', dict(lengths=[1.0, 'x', 1.0, 1.0]), r'^lengths: .*strings'),
    ('lengths_bool_array', dict(lengths=np.ones(4, bool)), r'^lengths: .*got booleans'),
    ('lengths_bool_in_list', dict(lengths=[True, 1.0, 1.0, 1.0]), r'^lengths: .*booleans'),
    ('lengths_bool_in_batch', dict(lengths=[L4, [1.0, 1.0, False, 1.0]]),
     r'^lengths: .*booleans'),
    ('lengths_none_entry', dict(lengths=[1.0, None, 1.0, 1.0]),
     r'^lengths: expected real numbers, got objects; use NaN for a missing'),
    ('lengths_complex', dict(lengths=np.ones(4) + 1j), r'^lengths: .*complex'),
    ('lengths_fraction', dict(lengths=[Fraction(1, 2)] * 4), r'^lengths: .*objects'),
    ('lengths_huge_int', dict(lengths=[10 ** 400, 1, 1, 1]), r'^lengths: .*objects'),
    ('lengths_dict', dict(lengths={'a': 1.0}), r'^lengths: .*objects'),
    ('lengths_datetime', dict(lengths=np.array(['2020-01-01'] * 4, 'datetime64[D]')),
     r'^lengths: .*datetimes'),
    ('lengths_ragged', dict(lengths=[[1.0, 1.0, 1.0, 1.0], [1.0]]), r'^lengths: '),
    ('lengths_scalar', dict(lengths=1.0), r'^lengths: expected shape \(4,\) or \(N, 4\)'),
    ('lengths_wrong_n', dict(lengths=np.ones(3)), r'^lengths: expected shape \(4,\)'),
    ('lengths_3d', dict(lengths=np.ones((2, 2, 4))), r'^lengths: expected shape'),
    ('angles_string', dict(lengths=L4, angles='north'), r'^angles: .*string'),
    ('angles_bool', dict(lengths=L4, angles=[False] * 4), r'^angles: .*booleans'),
    ('angles_complex', dict(angles=np.exp(1j * np.array(T4))), r'^angles: .*complex'),
    ('angles_wrong_n', dict(lengths=L4, angles=T4[:3]), r'^angles: expected shape \(4,\)'),
    ('shapes_differ', dict(lengths=M4, angles=T4), r'^lengths and angles must have the same'),
    ('batches_differ', dict(lengths=np.ones((2, 4)), angles=np.ones((3, 4))),
     r'^lengths and angles must have the same shape'),
    # standard deviations
    ('length_stddev_negative', dict(lengths=L4, length_stddev=-0.01),
     r'^length_stddev: standard deviations must be finite and > 0'),
    ('angle_stddev_zero', dict(lengths=L4, angle_stddev=0.0), r'^angle_stddev: .*> 0'),
    ('angle_stddev_nan_entry', dict(lengths=L4, angle_stddev=[0.1, np.nan, 0.1, 0.1]),
     r'^angle_stddev: .*finite'),
    ('length_stddev_inf', dict(lengths=L4, length_stddev=np.inf), r'^length_stddev: .*finite'),
    ('length_stddev_wrong_n', dict(lengths=L4, length_stddev=[0.1, 0.1]),
     r'^length_stddev: expected a scalar or shape \(4,\)'),
    ('length_stddev_2d', dict(lengths=L4, length_stddev=np.full((2, 4), 0.1)),
     r'^length_stddev: expected a scalar or shape \(4,\)'),
    ('length_stddev_bool', dict(lengths=L4, length_stddev=True), r'^length_stddev: .*True'),
    ('angle_stddev_bool_list', dict(lengths=L4, angle_stddev=[True] * 4),
     r'^angle_stddev: .*booleans'),
    ('length_stddev_string', dict(lengths=L4, length_stddev='0.01'), r'^length_stddev: .*str'),
    ('angle_stddev_complex', dict(lengths=L4, angle_stddev=0.1 + 0j), r'^angle_stddev: .*compl'),
    ('length_stddev_masked', dict(lengths=L4, length_stddev=_masked_stddev()),
     r'^length_stddev: masked entries are not allowed'),
    # initial guess
    ('guess_column', dict(lengths=L4, initial_guess=np.ones((3, 1))),
     r'^initial_guess: expected shape \(3,\) or \(1, 3\), got \(3, 1\) \(a column vector'),
    ('guess_two_values', dict(lengths=L4, initial_guess=[1.0, 2.0]),
     r'^initial_guess: expected shape \(3,\) or \(1, 3\)'),
    ('guess_batch_rows', dict(lengths=np.ones((5, 4)), initial_guess=np.zeros((4, 3))),
     r'^initial_guess: expected shape \(3,\) or \(5, 3\)'),
    ('guess_string', dict(lengths=L4, initial_guess='home'), r'^initial_guess: .*string'),
    ('guess_strings', dict(lengths=L4, initial_guess=['1', '1', '0']),
     r'^initial_guess: .*strings'),
    ('guess_bool', dict(lengths=L4, initial_guess=[True, 1.0, 0.0]),
     r'^initial_guess: .*booleans'),
    ('guess_none_entry', dict(lengths=L4, initial_guess=[1.0, None, 0.0]),
     r'^initial_guess: .*objects'),
    # method, fault exclusion, false-alarm rate
    ('method_unknown', dict(lengths=L4, method='kalman'), r"^method: expected one of .*'kalman'"),
    ('method_case', dict(lengths=L4, method='Fusion'), r"^method: .*'Fusion'"),
    ('method_none', dict(lengths=L4, method=None), r'^method: .*None'),
    ('method_list', dict(lengths=L4, method=['fusion']), r'^method: '),
    ('rate_string', dict(lengths=L4, false_alarm_rate='x'),
     r"^false_alarm_rate: expected a real number in \(0, 1\), got 'x'"),
    ('rate_numeric_string', dict(lengths=L4, false_alarm_rate='0.001'), r'^false_alarm_rate: '),
    ('rate_zero', dict(lengths=L4, false_alarm_rate=0.0), r'^false_alarm_rate: must be in'),
    ('rate_one', dict(lengths=L4, false_alarm_rate=1), r'^false_alarm_rate: must be in'),
    ('rate_nan', dict(lengths=L4, false_alarm_rate=float('nan')), r'^false_alarm_rate: must be'),
    ('rate_bool', dict(lengths=L4, false_alarm_rate=True), r'^false_alarm_rate: .*True'),
    ('rate_none', dict(lengths=L4, false_alarm_rate=None), r'^false_alarm_rate: .*None'),
    ('rate_array', dict(lengths=L4, false_alarm_rate=[1e-3]), r'^false_alarm_rate: '),
    ('exclusion_string', dict(lengths=L4, fault_exclusion='no'),
     r"^fault_exclusion: expected True or False, got 'no'"),
    ('exclusion_int', dict(lengths=L4, fault_exclusion=1), r'^fault_exclusion: .*got 1'),
    ('exclusion_none', dict(lengths=L4, fault_exclusion=None), r'^fault_exclusion: '),
]


@pytest.mark.parametrize('kwargs, pattern', [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_bad_input_raises_a_value_error_naming_the_argument(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern) as info:
        prepare_inputs(G4, **kwargs)
    message = str(info.value)
    assert '\n' not in message and len(message) <= 300, message


def test_geometry_must_be_a_geometry():
    with pytest.raises(ValueError, match=r'^geometry: expected a cdpm_fk.Geometry, got dict'):
        prepare_inputs({'anchors': []}, lengths=L4)


def test_methods_are_the_estimators():
    assert METHODS == estimators.METHODS


# ------------------------------------------------------------ valid inputs
def _legacy(geometry, lengths=None, angles=None, length_stddev=None, angle_stddev=None,
            initial_guess=None):
    """Return what the former ``estimators._prepare`` (test/reference_numpy.py) makes of them."""
    return reference_numpy._prepare(geometry, lengths, angles, length_stddev, angle_stddev,
                                    initial_guess)


def _rng_batch(geometry, N, seed):
    rng = np.random.default_rng(seed)
    poses = np.column_stack([rng.uniform(0.6, 1.4, N), rng.uniform(0.5, 1.2, N),
                             rng.uniform(-np.pi, np.pi, N)])
    L, T = geometry.inverse_kinematics(poses)
    L = L + rng.normal(0, 0.01, L.shape)
    T = T + rng.normal(0, 0.02, T.shape) + 2 * np.pi * rng.integers(-2, 3, T.shape)
    L[rng.random(L.shape) < 0.2] = np.nan
    L[rng.random(L.shape) < 0.05] = -1.0
    L[rng.random(L.shape) < 0.05] = 0.0
    L[rng.random(L.shape) < 0.05] = np.inf
    T[rng.random(T.shape) < 0.2] = np.nan
    T[rng.random(T.shape) < 0.05] = -np.inf
    return poses, L, T


def _valid_cases():
    poses, L, T = _rng_batch(G4, 50, 1)
    L3, T3 = G3.inverse_kinematics([1.0, 0.8, 0.3])
    guess = poses + 0.01
    guess[::7] = np.nan
    guess[3, 1] = np.inf
    return {
        'single_lists': (G4, dict(lengths=L4, angles=T4)),
        'single_arrays_float32': (G4, dict(lengths=np.float32(L4), angles=np.float32(T4))),
        'single_ints': (G3, dict(lengths=[1, 2, 1], angles=[0, 3, -4])),
        'lengths_only': (G3, dict(lengths=L3)),
        'angles_only': (G3, dict(angles=T3 + 6 * np.pi)),
        'nothing': (G3, dict()),
        'batch_missing_wrapped': (G4, dict(lengths=L, angles=T)),
        'batch_guess_rows': (G4, dict(lengths=L, angles=T, initial_guess=guess)),
        'batch_one_guess': (G4, dict(lengths=L, angles=T, initial_guess=[1.5, 1.0, 0.2])),
        'nan_guess': (G4, dict(lengths=L4, angles=T4, initial_guess=[np.nan] * 3)),
        'stddevs': (G4, dict(lengths=L, angles=T, length_stddev=0.02,
                             angle_stddev=[0.01, 0.02, 0.03, 0.04])),
        'stddev_numpy_scalar': (G4, dict(lengths=L4, length_stddev=np.float32(0.5))),
        'empty_batch': (G3, dict(lengths=np.zeros((0, 3)), angles=np.zeros((0, 3)))),
        'fortran_order': (G4, dict(lengths=np.asfortranarray(L), angles=np.asfortranarray(T))),
        'strided_view': (G4, dict(lengths=L[::2], angles=T[::2])),
    }


@pytest.mark.parametrize('case', list(_valid_cases()))
def test_valid_inputs_come_out_as_prepare_makes_them(case):
    geometry, kwargs = _valid_cases()[case]
    single, L, T, ml, ma, sl, st, guess = _legacy(geometry, **kwargs)
    got = prepare_inputs(geometry, **kwargs)
    assert isinstance(got, Inputs) and got.single is single
    N, n = L.shape
    assert got.shape == (N, n)
    for mine, theirs in ((got.lengths, L), (got.angles, T), (got.has_length, ml),
                         (got.has_angle, ma), (got.length_stddev, sl), (got.angle_stddev, st)):
        np.testing.assert_array_equal(mine, theirs)
        assert mine.dtype == theirs.dtype
    for a in (got.lengths, got.angles):
        assert a.dtype == np.float64 and a.flags.c_contiguous and a.shape == (N, n)
    assert got.guess.shape == (N, 3) and got.has_guess.shape == (N,)
    if guess is None:
        assert np.all(np.isnan(got.guess)) and not got.has_guess.any()
        assert got.guess_or_none() is None
    else:
        np.testing.assert_array_equal(got.guess, guess)
        np.testing.assert_array_equal(got.has_guess, np.all(np.isfinite(guess), axis=-1))
        usable = reference_numpy._usable_guess(guess)
        assert (got.guess_or_none() is None) == (usable is None)
    # the drop-in tuple: _prepare's, its guess through _usable_guess
    mine = got.as_prepare()
    theirs = (single, L, T, ml, ma, sl, st,
              None if guess is None else reference_numpy._usable_guess(guess))
    assert mine[0] is theirs[0] and (mine[7] is None) == (theirs[7] is None)
    for a, b in zip(mine[1:], theirs[1:]):
        if b is not None:
            np.testing.assert_array_equal(a, b)


def test_defaults_and_flags():
    got = prepare_inputs(G4, lengths=L4, method='paper', fault_exclusion=np.bool_(False),
                         false_alarm_rate=np.float32(0.01))
    assert got.method == 'paper' and got.fault_exclusion is False
    assert type(got.false_alarm_rate) is float
    assert got.false_alarm_rate == pytest.approx(0.01)
    assert prepare_inputs(G4, lengths=L4, false_alarm_rate=np.array(0.05)).false_alarm_rate \
        == 0.05
    got = prepare_inputs(G4)
    assert got.method == 'fusion' and got.fault_exclusion is True
    assert got.false_alarm_rate == 1e-3 and got.single and not got.has_length.any()


def test_masked_entries_are_missing():
    L = np.ma.masked_array(M4, mask=[[0, 1, 0, 0], [0, 0, 0, 1]])
    T = np.ma.masked_array([T4, T4], mask=[[1, 0, 0, 0], [0, 0, 0, 0]])
    got = prepare_inputs(G4, lengths=L, angles=T)
    np.testing.assert_array_equal(got.has_length, [[1, 0, 1, 1], [1, 1, 1, 0]])
    np.testing.assert_array_equal(got.has_angle, [[0, 1, 1, 1], [1, 1, 1, 1]])
    as_nan = prepare_inputs(G4, lengths=L.filled(np.nan), angles=T.filled(np.nan))
    np.testing.assert_array_equal(got.lengths, as_nan.lengths)
    np.testing.assert_array_equal(got.angles, as_nan.angles)
    # masked guess rows are "no guess"; the caller's arrays are untouched
    g = np.ma.masked_array([[1.5, 1.0, 0.2], [1.5, 1.0, 0.2]], mask=[[0, 0, 0], [0, 1, 0]])
    got = prepare_inputs(G4, lengths=L, initial_guess=g)
    np.testing.assert_array_equal(got.has_guess, [True, False])
    assert not np.isnan(np.ma.getdata(g)).any() and not np.isnan(np.ma.getdata(L)).any()


def test_inputs_do_not_alias_the_callers_arrays():
    L = np.array(M4)
    got = prepare_inputs(G4, lengths=L, initial_guess=np.zeros((2, 3)))
    got.lengths[0, 0] = -5.0
    got.guess[0, 0] = 7.0
    assert L[0, 0] == L4[0]


# ------------------------------------------------------------- Cramer-Rao
def test_crlb_platform_point_on_an_anchor_is_nan_not_linalgerror():
    """Issue 13 item 6: rho = 0 has no cable direction; the bound is NaN, no exception."""
    on_anchor = np.array([0.2, 1.9, 0.0])          # P_1 = t + p'_1 = b_1 = (0, 2)
    np.testing.assert_allclose(G3.platform_points(on_anchor)[0], G3.anchors[0], atol=1e-15)
    with np.errstate(all='raise'):                  # no floating-point warning leaks either
        crlb = cramer_rao_bound(G3, on_anchor)
        info = fisher_information(G3, on_anchor)
    assert crlb.shape == (3, 3) and np.all(np.isnan(crlb)) and np.all(np.isnan(info))
    batch = cramer_rao_bound(G3, [on_anchor, [1.0, 0.8, 0.3], [np.nan] * 3])
    assert np.all(np.isnan(batch[0])) and np.all(np.isnan(batch[2]))
    np.testing.assert_allclose(batch[1], cramer_rao_bound(G3, [1.0, 0.8, 0.3]))
    # that cable not in use: the other two cables' lengths and angles bound the pose
    use = [False, True, True]
    crlb = cramer_rao_bound(G3, on_anchor, use_lengths=use, use_angles=use)
    assert np.all(np.isfinite(crlb)) and np.all(np.linalg.eigvalsh(crlb) > 0)
