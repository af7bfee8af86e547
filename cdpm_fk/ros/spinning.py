"""
Executor choice and spinning shared by the cdpm_fk nodes (ROS glue).

``rclpy.experimental.EventsExecutor`` is 3-5x cheaper per message than the
SingleThreadedExecutor here; with the rclpy 7.1.6 wheels its ``spin()`` busy-loops
without firing timers and ignores SIGINT, while a ``spin_once(timeout_sec=...)``
loop works and idles at well under 1 % of a core.  Never a MultiThreadedExecutor:
it starves these single-callback-group nodes.
"""

import sys

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

__all__ = ['make_executor', 'spin', 'run_node']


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

    SIGINT and SIGTERM shut the context down from rclpy's signal thread, so a
    callback running at that moment can fail (``RCLError: Failed to publish:
    publisher's context is invalid``).  An exception raised once the context is
    down is that race and ends the spin quietly; one raised while the context
    is up is a bug and propagates.
    """
    ctx = context if context is not None else rclpy.get_default_context()
    while ctx.ok():
        try:
            executor.spin_once(timeout_sec=period_s)
        except Exception:  # noqa: BLE001 - re-raised unless the context is shutting down
            if ctx.ok():
                raise
            return


def run_node(make_node, *, name, args=None, errors=(ValueError,), on_exit=None, exit_code=2):
    """
    Run a node the Jazzy way: init, spin until shutdown, destroy, ``try_shutdown``.

    ``make_node()`` builds the node; an exception of type ``errors`` from it (a
    bad parameter or robot YAML) prints one line ``<name>: error: ...`` on stderr
    and exits with ``exit_code``, no traceback.  ``on_exit(node)`` runs before
    the node is destroyed (e.g. to print a summary).  KeyboardInterrupt and
    ExternalShutdownException end the spin quietly.
    """
    try:
        rclpy.init(args=args)
    except Exception as e:  # noqa: BLE001 - e.g. a malformed --params-file
        print(f'{name}: error: {e}'.splitlines()[0], file=sys.stderr)
        sys.exit(exit_code)
    node = None
    try:
        node = make_node()
        executor = make_executor()         # EventsExecutor, spun with spin_once
        executor.add_node(node)
        spin(executor)
    except errors as e:
        print(f'{name}: error: {e}', file=sys.stderr)
        sys.exit(exit_code)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            if on_exit is not None:
                on_exit(node)
            node.destroy_node()
        rclpy.try_shutdown()
