"""``python -m cdpm_fk.calibrate``: a simulated bag in, a calibrated robot file out."""

from dataclasses import replace
from pathlib import Path
import subprocess
import sys

import numpy as np

from cdpm_fk.core.geometry import Geometry, wrap_angle
from cdpm_fk.io import Recording, write_recording
from cdpm_fk.tools.calibrate import main

ROOT = Path(__file__).resolve().parents[1]
ROBOT = ROOT / 'config' / 'four_cable_robot.yaml'


def _bag(path, *, truth=True, N=2000, seed=0):
    """Write a recording of a robot with reel and angle-sensor offsets; return that robot."""
    g = Geometry.from_yaml(ROBOT)
    true = replace(g, length_offset=[0.03, -0.02, 0.04, -0.01],
                   length_scale=[1.004, 0.997, 1.0, 1.002],
                   angle_offset=wrap_angle(g.angle_offset + [0.05, -0.03, 0.02, 0.06]))
    rng = np.random.default_rng(seed)
    t = np.arange(N) / 100.0
    X = np.stack([1.5 + 0.7 * np.sin(2 * np.pi * 0.11 * t + np.pi / 2),
                  1.0 + 0.4 * np.sin(2 * np.pi * 0.17 * t),
                  0.4 * np.sin(2 * np.pi * 0.07 * t)], axis=-1)
    rho, theta = true.inverse_kinematics(X)
    L = true.reported_lengths(rho) + rng.standard_normal(rho.shape) * g.length_stddev
    A = true.theta_to_arm(theta + rng.standard_normal(theta.shape) * g.angle_stddev)
    rec = Recording(stamps_ns=(1_000_000_000 + np.arange(N) * 10_000_000).astype(np.int64),
                    lengths=L, arm_angles=A, truth=X if truth else None)
    write_recording(path, rec, geometry=g)
    return true


def test_calibrates_a_bag_and_writes_a_robot_file(tmp_path, capsys):
    true = _bag(tmp_path / 'bag')
    out = tmp_path / 'calibrated.yaml'
    assert main([str(tmp_path / 'bag'), '--robot', str(ROBOT), '--out', str(out),
                 '--parameters', 'length_offset,length_scale,angle_offset']) == 0
    text = capsys.readouterr().out
    assert '2000 samples' in text and 'cable_3.length_offset' in text and '95 % interval' in text
    cal = Geometry.from_yaml(out)                 # the strict loader reads it back
    # anchors and attachments not estimated: no gauge; the offsets are absolute
    np.testing.assert_array_equal(cal.anchors, Geometry.from_yaml(ROBOT).anchors)
    sd = cal.parameter_stddev['length_offset']
    assert np.all(sd > 0) and np.all(np.abs(cal.length_offset - true.length_offset) < 5 * sd)
    sd = cal.parameter_stddev['angle_offset']
    assert np.all(np.abs(wrap_angle(cal.angle_offset - true.angle_offset)) < 5 * sd)
    assert out.read_text().startswith('# Calibrated by python -m cdpm_fk.calibrate')


def test_known_poses_from_the_truth_topic(tmp_path, capsys):
    _bag(tmp_path / 'bag', N=800)
    out = tmp_path / 'c.yaml'
    assert main([str(tmp_path / 'bag'), '--robot', str(ROBOT), '--out', str(out),
                 '--known-poses', '--known-pose-stddev', '0.001,0.001,0.003']) == 0
    assert 'gauge fixed: none' in capsys.readouterr().out


def test_bad_input_exits_2_with_one_line(tmp_path, capsys):
    _bag(tmp_path / 'bag', truth=False, N=300)
    cases = [
        [str(tmp_path / 'missing'), '--robot', str(ROBOT), '--out', str(tmp_path / 'o.yaml')],
        [str(tmp_path / 'bag'), '--robot', str(tmp_path / 'nope.yaml'),
         '--out', str(tmp_path / 'o.yaml')],
        [str(tmp_path / 'bag'), '--robot', str(ROBOT), '--out', str(tmp_path / 'o.yaml'),
         '--parameters', 'anchors'],
        [str(tmp_path / 'bag'), '--robot', str(ROBOT), '--out', str(tmp_path / 'o.yaml'),
         '--known-poses'],
        [str(tmp_path / 'bag'), '--robot', str(ROBOT), '--out', str(tmp_path / 'o.yaml'),
         '--known-pose-stddev', '0,1'],
    ]
    for argv in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith('calibrate: error: '), err
    assert not (tmp_path / 'o.yaml').exists()


def test_module_entry_point_help():
    r = subprocess.run([sys.executable, '-m', 'cdpm_fk.calibrate', '--help'], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and '--known-poses' in r.stdout


def test_demo_calibration_runs_and_helps(tmp_path, capsys):
    from cdpm_fk.tools.demo_calibration import imperfect_robot, run
    out = run(robot=ROOT / 'config' / 'four_cable_pulleys.yaml', duration_s=20.0,
              rate_hz=50.0, seed=3, out=tmp_path)
    acc = out['accuracy']
    assert acc['calibrated file']['position_rms'] < 1.15 * acc['true robot']['position_rms']
    assert acc['nominal file']['position_rms'] > 2.0 * acc['true robot']['position_rms']
    assert 2.5 < acc['calibrated file']['nees'] < 4.0
    assert (tmp_path / 'calibrated.yaml').is_file() and (tmp_path / 'recording').is_dir()
    assert 'run again' in capsys.readouterr().out
    g = Geometry.from_yaml(ROOT / 'config' / 'four_cable_pulleys.yaml')
    a, b = imperfect_robot(g, seed=3), imperfect_robot(g, seed=3)
    np.testing.assert_array_equal(a.anchors, b.anchors)           # seeded
    assert np.all(np.abs(a.length_offset[1:]) <= 0.05) and np.any(a.length_offset != 0)
