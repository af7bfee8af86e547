"""
Executor choice and spinning shared by the cdpm_fk nodes (ROS glue).

``rclpy.experimental.EventsExecutor`` is 3-5x cheaper per message than the
SingleThreadedExecutor here; with the rclpy 7.1.6 wheels its ``spin()`` busy-loops
without firing timers and ignores SIGINT, while a ``spin_once(timeout_sec=...)``
loop works and idles at well under 1 % of a core.  Never a MultiThreadedExecutor:
it starves these single-callback-group nodes.
"""

import rclpy
from rclpy.executors import SingleThreadedExecutor

__all__ = ['make_executor', 'spin']


def make_executor(context=None):
    """
    ``rclpy.experimental.EventsExecutor`` where present, else SingleThreadedExecutor.

    Never a MultiThreadedExecutor: it starves this single-callback-group node.
    """
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:      # pragma: no cover - older rclpy
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


def spin(executor, context=None, *, period_s=0.1):
    """
    Spin ``executor`` until ``context`` (default: rclpy's) shuts down.

    A loop of ``spin_once`` rather than ``executor.spin()``: with the rclpy 7.1.6
    wheels, ``EventsExecutor.spin()`` busy-loops without firing timers and
    ignores SIGINT, while ``spin_once(timeout_sec=...)`` works.
    """
    ctx = context if context is not None else rclpy.get_default_context()
    while ctx.ok():
        executor.spin_once(timeout_sec=period_s)
