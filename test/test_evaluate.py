"""Fast checks of the evaluation study's core functions (data, not timing)."""

from pathlib import Path

import numpy as np
import pytest

from cdpm_fk import Geometry
from cdpm_fk.tools.evaluate import (grid_positions, METHODS, orientation_sweep, run_study,
                                    summarise)

ROBOT = Path(__file__).resolve().parent.parent / 'config' / 'default_robot.yaml'


@pytest.fixture(scope='module')
def geometry():
    return Geometry.from_yaml(ROBOT)


@pytest.fixture(scope='module')
def study(geometry):
    positions = grid_positions(geometry, nx=3, ny=2)
    return run_study(geometry, positions=positions, orientations_deg=(0.0, 120.0),
                     samples=300, seed=7)


def test_study_shapes(study):
    P = 3 * 2 * 2
    assert study['poses'].shape == (P, 3)
    assert set(study['methods']) >= set(METHODS)
    for m in METHODS:
        d = study['methods'][m]
        assert d['pos_err'].shape == (P, 300)
        assert d['valid'].dtype == bool


def test_fusion_beats_single_sensors_and_reaches_the_bound(study):
    s = summarise(study)
    assert s['fusion']['valid'] == 1.0
    assert s['fusion']['pos_rms_cm'] < 0.8 * s['lengths']['pos_rms_cm']
    assert s['fusion']['pos_rms_cm'] < 0.8 * s['angles']['pos_rms_cm']
    # never worse than the paper's method (equal at phi = 0 up to Monte-Carlo noise)
    assert s['fusion']['pos_rms_cm'] <= 1.01 * s['paper']['pos_rms_cm']
    assert s['fusion']['phi_rms_deg'] <= 1.01 * s['paper']['phi_rms_deg']
    # within a few % of the Cramer-Rao bound (Monte-Carlo spread ~ 2 % here)
    assert abs(s['fusion']['pos_eff'] - 1.0) < 0.06
    assert abs(s['fusion']['phi_eff'] - 1.0) < 0.06
    assert s['fusion']['pos_rms_cm'] == pytest.approx(s['crlb']['pos_rms_cm'], rel=0.06)


def test_fusion_covariance_is_consistent(study):
    s = summarise(study)
    assert s['fusion']['nees_mean'] == pytest.approx(3.0, rel=0.1)
    assert s['fusion']['coverage95'] == pytest.approx(0.95, abs=0.02)


def test_paper_breaks_down_near_180_and_fusion_does_not(geometry):
    positions = grid_positions(geometry, nx=2, ny=1, margin=0.2)
    sweep = orientation_sweep(geometry, positions=positions,
                              orientations_deg=(0.0, 90.0, 175.0, 180.0), samples=200, seed=3)
    near = np.array([False, False, True, True])
    paper_bias = np.abs(sweep['paper']['bias_deg'][near]).max()
    fusion_bias = np.abs(sweep['fusion']['bias_deg'][near]).max()
    assert paper_bias > 5.0 * max(fusion_bias, 0.1)
    assert np.all(sweep['fusion']['rms_deg'] < 1.15 * sweep['crlb_phi_deg'])
    assert sweep['paper']['rms_deg'][near].max() > 3.0 * sweep['crlb_phi_deg'][near].max()
