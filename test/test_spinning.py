"""
``cdpm_fk.ros.spinning.spin`` and the shutdown race behind a SIGINT.

rclpy shuts the context down from its signal thread, so a callback that is
running at that moment fails (``RCLError: Failed to publish: publisher's
context is invalid``).  The race is made deterministic here: the callback shuts
the context down itself, then publishes.
"""

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.node import Node  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from cdpm_fk.ros.spinning import make_executor, spin  # noqa: E402


@pytest.fixture
def node_and_executor(ros_context, ros_namespace):
    node = Node('spinner', namespace=ros_namespace, context=ros_context)
    executor = make_executor(context=ros_context)
    executor.add_node(node)
    yield node, executor
    executor.shutdown()
    node.destroy_node()


def test_a_publish_failing_during_shutdown_ends_the_spin_quietly(node_and_executor, ros_context):
    node, executor = node_and_executor
    pub = node.create_publisher(String, 'chatter', 10)
    failures = []

    def tick():
        ros_context.shutdown()                  # what SIGINT does from rclpy's signal thread
        try:
            pub.publish(String(data='x'))
        except Exception as e:  # noqa: BLE001 - recorded, then re-raised into the executor
            failures.append(e)
            raise

    node.create_timer(0.01, tick)
    spin(executor, ros_context, period_s=0.05)  # returns; does not raise
    assert len(failures) == 1 and 'context is invalid' in str(failures[0])


def test_a_callback_failing_while_the_context_is_up_propagates(node_and_executor, ros_context):
    node, executor = node_and_executor

    def tick():
        raise RuntimeError('a bug in a callback')

    node.create_timer(0.01, tick)
    with pytest.raises(RuntimeError, match='a bug in a callback'):
        spin(executor, ros_context, period_s=0.05)
    assert ros_context.ok()


def test_a_stop_signal_ends_the_spin_and_a_second_is_ignored(node_and_executor, ros_context):
    import os
    import signal

    from cdpm_fk.ros.spinning import StopRequest

    node, executor = node_and_executor
    previous = signal.getsignal(signal.SIGINT)
    stop = StopRequest().install()
    ticks = []

    def tick():
        ticks.append(1)
        if len(ticks) == 3:
            os.kill(os.getpid(), signal.SIGINT)     # no KeyboardInterrupt: a flag
            os.kill(os.getpid(), signal.SIGINT)     # the second one: ignored

    node.create_timer(0.01, tick)
    try:
        spin(executor, ros_context, period_s=0.05, stop=stop)
    finally:
        stop.uninstall()
    # two SIGINTs back to back: the second is merged into the first while it is still
    # pending (POSIX does not queue standard signals), or counted and ignored
    assert stop.requested and stop.signum == signal.SIGINT and stop.count in (1, 2)
    assert len(ticks) >= 3 and ros_context.ok()     # the context is ours to shut down
    assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN   # a late one cannot kill
    signal.signal(signal.SIGINT, previous)
