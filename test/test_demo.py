"""Smoke tests of ``python -m cdpm_fk.tools.demo`` (what ``make demo`` runs)."""

import importlib.util
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from conftest import wait_for

HAVE_FUSION_NODE = importlib.util.find_spec('cdpm_fk.ros.fusion_node') is not None
needs_fusion = pytest.mark.skipif(
    not HAVE_FUSION_NODE, reason='cdpm_fk/ros/fusion_node.py not in this checkout yet '
                                 '(the demo runs it); this test must run once it lands')


def _demo(args, env, timeout_s=120):
    return subprocess.run([sys.executable, '-m', 'cdpm_fk.tools.demo'] + args, env=env,
                          capture_output=True, text=True, timeout=timeout_s)


def _child_pids(text):
    return [int(p) for p in re.findall(r'started \w+ \(pid (\d+)\)', text)]


def _gone(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:                                   # a zombie would still answer: check its state
        with open(f'/proc/{pid}/stat') as f:
            return f.read().split(')')[-1].split()[0] == 'Z'
    except OSError:
        return True


@pytest.mark.ros
@pytest.mark.slow
@needs_fusion
def test_demo_runs_prints_the_table_and_leaves_nothing_behind(ros_env):
    r = _demo(['--duration', '3'], ros_env)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    assert f'ROS_DOMAIN_ID={ros_env["ROS_DOMAIN_ID"]}' in r.stdout
    live = [ln for ln in r.stdout.splitlines() if re.match(r'\s+t=\s*[\d.]+ s\s+poses', ln)]
    assert len(live) >= 2, out                           # one line per second
    m = re.search(r'^fused \(fusion_node\)\s+(\d+)\s+([\d.]+)\s+([\d.]+)', r.stdout, re.M)
    assert m, out
    n, rms_cm, bound_cm = int(m.group(1)), float(m.group(2)), float(m.group(3))
    assert n >= 200                                      # 3 s at 200 Hz, most of them fused
    assert 0.3 * bound_cm < rms_cm < 3.0 * bound_cm      # near the Cramer-Rao bound
    assert re.search(r'^lengths only \(core\)\s+\d+', r.stdout, re.M)
    assert re.search(r'^angles only \(core\)\s+\d+', r.stdout, re.M)
    pids = _child_pids(r.stdout)
    assert len(pids) == 3
    assert all(_gone(p) for p in pids)


@pytest.mark.ros
@pytest.mark.slow
@needs_fusion
def test_demo_interrupted_stops_its_children(ros_env, tmp_path):
    log = open(tmp_path / 'demo.log', 'w+')
    p = subprocess.Popen([sys.executable, '-m', 'cdpm_fk.tools.demo', '--duration', '60'],
                         env=ros_env, stdout=log, stderr=subprocess.STDOUT, text=True)
    try:
        def text():
            log.flush()
            return (tmp_path / 'demo.log').read_text()
        assert wait_for(lambda: 'running; live figures' in text() or p.poll() is not None,
                        60.0), text()
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=60)
        except subprocess.TimeoutExpired:   # seen once under a CPU hog: show where it was
            pytest.fail(f'the demo did not exit within 60 s of SIGINT:\n{text()[-4000:]}')
        out = text()
        assert p.returncode == 130, out
        assert 'fused (fusion_node)' in out                # the table of what was measured
        pids = _child_pids(out)
        assert len(pids) == 3 and all(_gone(q) for q in pids)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)
        log.close()


def test_demo_missing_fusion_module_is_a_clear_error(ros_env):
    t0 = time.monotonic()
    r = _demo(['--duration', '1', '--fusion-module', 'cdpm_fk.no_such_fusion_node'], ros_env)
    assert r.returncode == 1
    assert "the fusion node module 'cdpm_fk.no_such_fusion_node'" in r.stderr
    assert 'Traceback' not in r.stderr and time.monotonic() - t0 < 30


def test_demo_bad_geometry_file_is_one_error_line(ros_env, tmp_path):
    bad = tmp_path / 'robot.yaml'
    bad.write_text('frame_id: base\nsensors: {length_stddev: 0.01, angle_stddev: 0.02}\n'
                   'cables: []\n')
    r = _demo(['--duration', '1', '--geometry-file', str(bad)], ros_env)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and 'at least 3 cables' in lines[0] and str(bad) in lines[0]
