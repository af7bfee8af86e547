"""
Executor choice, signal handling and spinning shared by the cdpm_fk nodes (ROS glue).

``rclpy.experimental.EventsExecutor`` is 3-5x cheaper per message than the
SingleThreadedExecutor here; with the rclpy 7.1.6 wheels its ``spin()`` busy-loops
without firing timers and ignores SIGINT, while a ``spin_once(timeout_sec=...)``
loop works and idles at well under 1 % of a core.  Never a MultiThreadedExecutor:
it starves these single-callback-group nodes.

Signals.  rclpy's own handler shuts the context down from its signal thread and
Python's default one raises ``KeyboardInterrupt`` wherever the main thread happens
to be: inside a callback (the EventsExecutor then logs it as ``[FATAL] ...
Exception in 'timers' callback: Failed to publish log message to rosout:
publisher's context is invalid``) or inside pybind11 code, where a second SIGINT
a few milliseconds later (``timeout -s INT`` on ``ros2 launch``, which forwards
its own, or a user pressing Ctrl-C twice) aborts the process (``terminate called
after throwing an instance of 'pybind11::error_already_set'``, SIGABRT).  So
:func:`run_node` initialises rclpy with ``SignalHandlerOptions.NO`` and installs
:class:`StopRequest`: SIGINT and SIGTERM only set a flag that the spin loop reads
between two ``spin_once`` calls; the node is then finished (``on_exit``),
destroyed and rclpy shut down, once, from the main thread with the context still
valid.  Any further SIGINT/SIGTERM is ignored.  Exit code 0 after a signal.
"""

import signal
import sys

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

__all__ = ['make_executor', 'spin', 'run_node', 'StopRequest', 'EXIT_USAGE', 'usage_text']

#: Exit code of every cdpm_fk node for a usage or configuration error (bad
#: parameter, bad robot file, bad ``--ros-args``): 2, as argparse and most Unix
#: tools use for usage errors.  0 after SIGINT/SIGTERM or ``--help``.
EXIT_USAGE = 2

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequest:
    """
    SIGINT/SIGTERM as a flag: the first signal requests the stop, later ones are ignored.

    The handler runs in the main thread between two bytecodes and raises nothing,
    so no ``KeyboardInterrupt`` can surface inside a callback or inside rclpy's
    C++ code.

    Attributes
    ----------
    signum : int or None
        The first signal received.
    count : int
        Signals received (the second and later ones are ignored).

    """

    def __init__(self):
        self.signum = None
        self.count = 0
        self._previous = {}

    @property
    def requested(self) -> bool:
        """Whether a stop signal arrived."""
        return self.signum is not None

    def handler(self, signum, frame):
        """Record ``signum``; nothing else (no exception, no I/O)."""
        self.count += 1
        if self.signum is None:
            self.signum = signum

    def install(self):
        """Install the handler for SIGINT and SIGTERM (main thread only)."""
        for sig in _STOP_SIGNALS:
            self._previous[sig] = signal.signal(sig, self.handler)
        return self

    def uninstall(self):
        """
        Restore the previous handlers, or ignore the signals if one arrived.

        After a stop signal the process is going down: a late second SIGINT must
        not kill it with the default action during interpreter finalisation.
        """
        for sig, previous in self._previous.items():
            signal.signal(sig, signal.SIG_IGN if self.requested else previous)
        self._previous = {}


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


def spin(executor, context=None, *, period_s=0.1, stop=None):
    """
    Spin ``executor`` until ``context`` (default: rclpy's) shuts down or ``stop`` is requested.

    A loop of ``spin_once`` rather than ``executor.spin()``: with the rclpy 7.1.6
    wheels, ``EventsExecutor.spin()`` busy-loops without firing timers and
    ignores SIGINT, while ``spin_once(timeout_sec=...)`` works.  ``stop`` (a
    :class:`StopRequest`) is read between two ``spin_once`` calls, so the loop
    ends within ``period_s`` of a signal.

    Where the context is shut down by someone else (rclpy's signal handler in a
    process that kept it, a test), a callback running at that moment can fail
    (``RCLError: Failed to publish: publisher's context is invalid``).  An
    exception raised once the context is down is that race and ends the spin
    quietly; one raised while the context is up is a bug and propagates.
    """
    ctx = context if context is not None else rclpy.get_default_context()
    while ctx.ok() and not (stop is not None and stop.requested):
        try:
            executor.spin_once(timeout_sec=period_s)
        except Exception:  # noqa: BLE001 - re-raised unless the context is shutting down
            if ctx.ok():
                raise
            return


def usage_text(name, description, parameters):
    """
    Return the usage of node ``name`` with its parameters ``[(name, default, text)]``.

    What ``--help`` / ``-h`` before ``--ros-args`` prints (exit code 0).
    """
    lines = [f'usage: ros2 run cdpm_fk {name} [--help] [--ros-args -p NAME:=VALUE ... '
             f'--params-file FILE -r FROM:=TO ...]', '', description.strip(), '',
             'parameters (-p NAME:=VALUE):']
    for pname, default, text in parameters:
        lines += [f'  {pname} (default {default!r})', f'      {text}']
    lines += ['', f'exit codes: 0 after SIGINT/SIGTERM or --help, {EXIT_USAGE} for a bad '
              f'parameter, robot file or command line']
    return '\n'.join(lines)


def _wants_help(args):
    argv = sys.argv[1:] if args is None else list(args)
    if '--ros-args' in argv:
        argv = argv[:argv.index('--ros-args')]
    return '-h' in argv or '--help' in argv


def run_node(make_node, *, name, args=None, errors=(ValueError,), on_exit=None,
             exit_code=EXIT_USAGE, help_text=None, warmup=None):
    """
    Run a node the Jazzy way: init, spin until a stop signal, finish, destroy, shut down.

    ``make_node()`` builds the node; an exception of type ``errors`` from it (a
    bad parameter or robot YAML) prints one line ``<name>: error: ...`` on stderr
    and returns ``exit_code``, no traceback.  ``on_exit(node)`` runs before the
    node is destroyed, with the context still valid (e.g. to log a summary).
    SIGINT/SIGTERM (see :class:`StopRequest`) and ExternalShutdownException end
    the spin quietly.  ``help_text()`` returns the usage printed for
    ``--help``.  ``warmup()`` (e.g. compiling the estimation kernels, up to a
    minute on a first start) runs before rclpy is initialised, where Ctrl-C
    still interrupts it at once (exit code 0).

    Returns
    -------
    int
        The process exit code: 0, or ``exit_code``.

    """
    if help_text is not None and _wants_help(args):
        print(help_text())
        return 0
    if warmup is not None:
        try:
            warmup()
        except KeyboardInterrupt:
            return 0
    stop = StopRequest().install()
    try:
        return _run(make_node, name, args, errors, on_exit, exit_code, stop)
    finally:
        stop.uninstall()


def _run(make_node, name, args, errors, on_exit, exit_code, stop):
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as e:  # noqa: BLE001 - e.g. a malformed --params-file
        print(f'{name}: error: {e}'.splitlines()[0], file=sys.stderr)
        return exit_code
    node = executor = None
    rc = 0
    try:
        node = make_node()
        executor = make_executor()         # EventsExecutor, spun with spin_once
        executor.add_node(node)
        spin(executor, stop=stop)
    except errors as e:
        print(f'{name}: error: {e}', file=sys.stderr)
        rc = exit_code
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            if on_exit is not None:
                on_exit(node)
            if executor is not None:
                executor.remove_node(node)
            node.destroy_node()
        if executor is not None:
            executor.shutdown()
        rclpy.try_shutdown()
    return rc
