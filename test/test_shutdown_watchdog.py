"""
The shutdown watchdog of ``cdpm_fk.ros.spinning.run_node``, in real processes.

A teardown that does not return (here: injected, an ``on_exit`` that blocks, or
an ``rclpy.try_shutdown`` that blocks) ends ``SHUTDOWN_TIMEOUT_S`` after the
stop signal: one line on stderr naming the file with every thread's stack, exit
0 when the node was already finished and destroyed, 1 when it was not.  A
normal stop exits at once and writes no such file.
"""

import signal
import subprocess
import sys
import textwrap
import time

from conftest import wait_for
import pytest

pytest.importorskip('rclpy')

from cdpm_fk.ros.spinning import SHUTDOWN_TIMEOUT_S, WATCHDOG_MARKER  # noqa: E402

pytestmark = pytest.mark.ros

SCRIPT = textwrap.dedent('''
    import sys, time
    import rclpy
    from rclpy.node import Node
    from cdpm_fk.ros import spinning
    hang = sys.argv[1]
    if hang == 'middleware':
        real = rclpy.try_shutdown
        def try_shutdown(*a, **k):
            real(*a, **k)
            time.sleep(600)
        rclpy.try_shutdown = try_shutdown
    def make_node():
        node = Node('watchdog_probe', namespace=sys.argv[2])
        node.get_logger().info('probe ready')
        print('probe ready', flush=True)
        return node
    def on_exit(node):
        print('on_exit', flush=True)
        if hang == 'node':
            time.sleep(600)
    sys.exit(spinning.run_node(make_node, name='watchdog_probe', args=sys.argv[3:],
                               on_exit=on_exit))
''')


@pytest.mark.timeout(60)
@pytest.mark.parametrize('hang, code', [('none', 0), ('middleware', 0), ('node', 1)])
def test_a_hung_teardown_ends_within_the_watchdog_timeout(ros_env, tmp_path,
                                                          ros_namespace, hang, code):
    script = tmp_path / 'probe.py'
    script.write_text(SCRIPT)
    log = tmp_path / 'probe.log'
    with open(log, 'w') as out:
        proc = subprocess.Popen([sys.executable, str(script), hang, ros_namespace],
                                env=ros_env, stdout=out, stderr=subprocess.STDOUT)
        try:
            assert wait_for(lambda: 'probe ready' in log.read_text(), 40), log.read_text()
            proc.send_signal(signal.SIGINT)
            time.sleep(0.002)
            proc.send_signal(signal.SIGINT)
            t0 = time.monotonic()
            rc = proc.wait(timeout=SHUTDOWN_TIMEOUT_S + 15)
            elapsed = time.monotonic() - t0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
    text = log.read_text()
    assert rc == code, text
    assert 'on_exit' in text and 'Traceback' not in text
    stacks = sorted((tmp_path / 'ros_log').glob('watchdog_probe-shutdown-*.txt'))
    if hang == 'none':
        assert WATCHDOG_MARKER not in text and not stacks
        assert elapsed < SHUTDOWN_TIMEOUT_S, elapsed
        return
    lines = [ln for ln in text.splitlines() if WATCHDOG_MARKER in ln]
    assert len(lines) == 1, text
    assert f'exiting with code {code}' in lines[0]
    assert ('middleware' in lines[0]) == (hang == 'middleware')
    assert SHUTDOWN_TIMEOUT_S - 0.5 <= elapsed <= SHUTDOWN_TIMEOUT_S + 10, elapsed
    assert len(stacks) == 1 and str(stacks[0]) in lines[0]
    dump = stacks[0].read_text()
    hung_in = 'try_shutdown' if hang == 'middleware' else 'on_exit'
    assert 'most recent call first' in dump and f' in {hung_in}' in dump, dump
