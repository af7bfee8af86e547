"""
Shared test fixtures: ROS isolation in one place.

Every ROS process or context a test starts runs with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (DDS never leaves loopback), a
test-private ``ROS_DOMAIN_ID`` and ``ROS_HOME``/``ROS_LOG_DIR`` under the
test's temporary folder, and uses a namespace no other test uses.
"""

import itertools
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest

REPO = Path(__file__).resolve().parent.parent

# Set before anything imports rclpy, so in-process contexts inherit it too.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))
os.environ.setdefault('ROS_LOG_DIR', str(REPO / '.ros' / 'log'))
os.environ.setdefault('ROS_HOME', str(REPO / '.ros'))

_counter = itertools.count()


def _domain_id():
    # 100..219: clear of the Makefile's default (61); spread by pid so parallel
    # pytest runs on one machine rarely share a domain (namespaces keep them
    # apart even when they do).
    return 100 + (os.getpid() * 13 + next(_counter)) % 120


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@pytest.fixture(autouse=True)
def _stop_signals_restored():
    """
    Leave SIGINT, SIGTERM and SIGHUP as the test found them: handlers and mask.

    A node stopped in-process by a signal leaves its stop signals ignored (the
    process is going down, cdpm_fk/ros/spinning.py), and a node runs with them
    blocked in the main thread; in pytest's process either would leak into every
    later child (both are inherited through exec): a demo that runs on through its
    SIGINT (test_demo failed so, in the full suite only).
    """
    saved = {sig: signal.getsignal(sig) for sig in _STOP_SIGNALS}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, [])         # the current mask
    yield
    for sig, handler in saved.items():
        if handler is not None and signal.getsignal(sig) is not handler:
            signal.signal(sig, handler)
    signal.pthread_sigmask(signal.SIG_SETMASK, mask)


@pytest.fixture
def ros_domain_id():
    """Return a test-private ROS domain id."""
    return _domain_id()


@pytest.fixture
def ros_namespace(request):
    """Return a namespace unique to this test (and this pytest process)."""
    name = ''.join(ch if ch.isalnum() else '_' for ch in request.node.name)[:40]
    return f'/t{os.getpid()}_{next(_counter)}_{name}'


@pytest.fixture
def ros_env(tmp_path, ros_domain_id):
    """Environment for a ROS child process: loopback only, private domain and logs."""
    env = dict(os.environ)
    env.update({
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'ROS_DOMAIN_ID': str(ros_domain_id),
        'ROS_HOME': str(tmp_path / 'ros_home'),
        'ROS_LOG_DIR': str(tmp_path / 'ros_log'),
        'PYTHONPATH': str(REPO) + os.pathsep + env.get('PYTHONPATH', ''),
        'PYTHONUNBUFFERED': '1',
    })
    return env


@pytest.fixture
def ros_context(ros_domain_id):
    """Yield an rclpy Context of this test's own, on its private domain, shut down after."""
    rclpy = pytest.importorskip('rclpy')
    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    yield context
    rclpy.try_shutdown(context=context)


class ProcessHandle:
    """A child process started by :func:`start_process`; stopped at teardown."""

    def __init__(self, popen, log_path):
        self.popen = popen
        self.log_path = log_path

    def output(self):
        return Path(self.log_path).read_text(errors='replace')

    def alive(self):
        return self.popen.poll() is None

    def stop(self, timeout_s=10.0):
        """SIGINT, then SIGKILL after ``timeout_s``; returns the exit code."""
        if self.popen.poll() is None:
            self.popen.send_signal(2)
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout=timeout_s)
        return self.popen.returncode

    def stop_cleanly(self, timeout_s=10.0):
        """SIGINT; assert exit code 0 and no traceback, showing the output's tail if not."""
        rc = self.stop(timeout_s)
        out = self.output()
        assert rc == 0 and 'Traceback' not in out, f'exit code {rc}; output:\n{out[-4000:]}'


@pytest.fixture
def start_process(ros_env, tmp_path):
    """Start ``python -m <module> <args>`` (or any argv) as a ROS child process."""
    handles = []

    def start(argv, *, env=None, name='proc'):
        if isinstance(argv, str):
            argv = [sys.executable, '-m', argv]
        log_path = tmp_path / f'{name}_{len(handles)}.log'
        log = open(log_path, 'w')
        popen = subprocess.Popen(argv, env=env or ros_env, stdout=log,
                                 stderr=subprocess.STDOUT, cwd=str(tmp_path))
        log.close()
        h = ProcessHandle(popen, log_path)
        handles.append(h)
        return h

    yield start
    for h in handles:
        h.stop()


def wait_for(predicate, timeout_s, *, spin=None, period_s=0.01):
    """Poll ``predicate`` (spinning ``spin()`` between polls) until true or timeout."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if spin is not None:
            spin()
        if predicate():
            return True
        if spin is None:
            time.sleep(period_s)
    return bool(predicate())
