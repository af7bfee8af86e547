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

The signals are blocked in the main thread before rclpy starts (so every DDS
thread inherits the mask) and taken by a small waiter thread with
``sigtimedwait``: the stop is requested even while the main thread is inside a
C++ call, and a shutdown watchdog is armed at that moment.  If the process is
still alive :data:`SHUTDOWN_TIMEOUT_S` later (a shutdown that does not
return: seen once, sim_sensor_node in a loaded CI run of two SIGINTs, where it
was not reproduced in 65 runs since; the cause is not identified), the
watchdog writes the stacks of every thread to a file in the ROS log directory,
prints one line naming it and ends the process with ``os._exit``: exit 0 when
the node was already finished and destroyed (only rclpy/DDS teardown hung), 1
otherwise.  This is before ``ros2 launch`` escalates to SIGTERM (5 s) and
well before systemd's stop timeout.
"""

import faulthandler
import os
import signal
import sys
import threading

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

__all__ = ['make_executor', 'spin', 'run_node', 'StopRequest', 'EXIT_USAGE', 'usage_text',
           'SHUTDOWN_TIMEOUT_S']

#: Exit code of every cdpm_fk node for a usage or configuration error (bad
#: parameter, bad robot file, bad ``--ros-args``): 2, as argparse and most Unix
#: tools use for usage errors.  0 after SIGINT/SIGTERM or ``--help``.
EXIT_USAGE = 2

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

#: Seconds from the stop signal to a forced exit by the shutdown watchdog [s].
SHUTDOWN_TIMEOUT_S = 4.0
#: First words of the watchdog's line on stderr (the shutdown tests look for them).
WATCHDOG_MARKER = 'shutdown watchdog:'


class StopRequest:
    """
    SIGINT/SIGTERM as a flag: the first signal requests the stop, later ones are ignored.

    :meth:`install` sets a Python handler (runs in the main thread between two
    bytecodes and raises nothing, so no ``KeyboardInterrupt`` can surface inside a
    callback or inside rclpy's C++ code), blocks the signals in the calling thread
    (threads started later, e.g. by DDS, inherit the mask) and starts a waiter
    thread that takes them with ``sigtimedwait``, so a stop is seen even while the
    main thread is stuck in C++.  With ``watchdog_s`` the waiter also arms, on the
    first signal, a timer that ends a shutdown that does not finish (see the
    module docstring); :meth:`finished` marks the node as done.

    Attributes
    ----------
    signum : int or None
        The first signal received.
    count : int
        Signals received (the second and later ones are ignored; one sent while
        the previous is still pending is merged into it, as POSIX does).

    """

    def __init__(self, *, name='node', watchdog_s=None):
        self.signum = None
        self.count = 0
        self.name = name
        self.watchdog_s = watchdog_s
        self._previous = {}
        self._waiter = None
        self._closing = threading.Event()
        self._watchdog = None
        self._node_finished = False

    @property
    def requested(self) -> bool:
        """Whether a stop signal arrived."""
        return self.signum is not None

    def handler(self, signum, frame):
        """Record ``signum``; nothing else (no exception, no lock, no I/O)."""
        self.count += 1
        if self.signum is None:
            self.signum = signum

    def finished(self):
        """Mark the node as finished and destroyed (the watchdog then exits with 0)."""
        self._node_finished = True

    def _wait(self):
        # The watchdog is armed here, never in the handler: a signal handler runs
        # in the main thread between two bytecodes, and a second signal can arrive
        # while the first handler runs (starting a thread from a handler that a
        # nested handler then waits for deadlocks).
        while not self._closing.is_set():
            sig = signal.sigtimedwait(_STOP_SIGNALS, 0.05)
            if sig is not None:
                self.handler(sig.si_signo, None)
            if self.requested and self.watchdog_s is not None and self._watchdog is None:
                self._watchdog = threading.Timer(self.watchdog_s, self._expired)
                self._watchdog.daemon = True
                self._watchdog.start()

    def _expired(self):
        code = 0 if self._node_finished else 1
        stage = ('rclpy/middleware teardown' if self._node_finished
                 else 'the node\'s shutdown')
        where = 'not written'
        try:
            path = os.path.join(_log_dir(), f'{self.name}-shutdown-{os.getpid()}.txt')
            with open(path, 'w') as f:
                faulthandler.dump_traceback(file=f, all_threads=True)
            where = path
        except OSError as e:
            where = f'not written: {e}'
        finally:
            try:
                sys.stderr.write(f'{self.name}: {WATCHDOG_MARKER} {stage} did not finish '
                                 f'{self.watchdog_s:g} s after the stop signal; exiting with '
                                 f'code {code} (stacks: {where})\n')
                sys.stderr.flush()
                sys.stdout.flush()
            finally:
                os._exit(code)

    def install(self):
        """Install the handler, block the signals here and start the waiter (main thread)."""
        for sig in _STOP_SIGNALS:
            self._previous[sig] = signal.signal(sig, self.handler)
        signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
        self._closing.clear()
        self._waiter = threading.Thread(target=self._wait, name='cdpm_fk-stop', daemon=True)
        self._waiter.start()
        return self

    def uninstall(self):
        """
        Stop the waiter, restore the handlers and the signal mask.

        After a stop signal the process is going down: the signals stay ignored,
        so a late second SIGINT cannot kill it with the default action during
        interpreter finalisation, and an armed watchdog stays armed through the
        interpreter's exit (a daemon timer: it dies with a process that exits).
        """
        self._closing.set()
        if self._waiter is not None:
            self._waiter.join()
            self._waiter = None
        for sig, previous in self._previous.items():
            signal.signal(sig, signal.SIG_IGN if self.requested else previous)
        self._previous = {}
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)


def _log_dir():
    """Return the ROS log directory (``ROS_LOG_DIR``, ``ROS_HOME/log``, ``~/.ros/log``)."""
    try:
        from rclpy.logging import get_logging_directory
        path = str(get_logging_directory())
    except Exception:  # noqa: BLE001 - any failure: the temporary directory
        import tempfile
        path = tempfile.gettempdir()
    os.makedirs(path, exist_ok=True)
    return path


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
    stop = StopRequest(name=name, watchdog_s=SHUTDOWN_TIMEOUT_S).install()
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
        stop.finished()
        if executor is not None:
            executor.shutdown()
        rclpy.try_shutdown()
    return rc
