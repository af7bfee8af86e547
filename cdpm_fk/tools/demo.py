"""
The main job: ``make demo`` runs the simulated robot, the fusion and the monitor.

``python -m cdpm_fk.tools.demo --duration 20 [--geometry-file F]`` starts
``sim_sensor_node``, ``fusion_node`` and ``accuracy_monitor`` as child
processes, prints one live line per second, stops them in order (sensors,
fusion, monitor) and prints the final table: the fused pose's RMS error
against ground truth next to the Cramer-Rao bound, and what the lengths-only
and angles-only estimators give on the same data.

Isolation, whoever runs it: DDS stays on loopback
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), on ``--domain-id`` (default:
``$ROS_DOMAIN_ID``, else 61), under a namespace of its own
(``/cdpm_demo_<pid>``), with ROS logs under ``.ros/`` unless ``ROS_LOG_DIR``
is set.  Children never outlive the demo: they are stopped on every exit path,
and on Linux the kernel kills them if the demo itself is killed.

Exit codes: 0 ok; 1 a child failed or no pose was matched; 2 bad arguments;
130 interrupted (the table of what was measured is still printed).

"""

import argparse
import importlib.util
import json
import os
from pathlib import Path
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time

__all__ = ['main', 'run_demo', 'child_env']

REPO = Path(__file__).resolve().parents[2]
DEFAULT_DOMAIN_ID = 61
STARTUP_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 10.0


class DemoError(RuntimeError):
    """A failure with a message for the user (exit code 1)."""


def child_env(*, domain_id=None, base=None):
    """
    Environment of the demo's children: loopback only, one domain, logs under ``.ros/``.

    Parameters
    ----------
    domain_id : int, optional
        Default ``$ROS_DOMAIN_ID`` if set, else 61.
    base : dict, optional
        Environment to start from (default ``os.environ``).

    Returns
    -------
    dict

    """
    env = dict(os.environ if base is None else base)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if domain_id is None:
        domain_id = env.get('ROS_DOMAIN_ID') or DEFAULT_DOMAIN_ID
    env['ROS_DOMAIN_ID'] = str(int(domain_id))
    env.setdefault('ROS_HOME', str(REPO / '.ros'))
    env.setdefault('ROS_LOG_DIR', str(Path(env['ROS_HOME']) / 'log'))
    env['PYTHONPATH'] = str(REPO) + (os.pathsep + env['PYTHONPATH']
                                     if env.get('PYTHONPATH') else '')
    env['PYTHONUNBUFFERED'] = '1'
    return env


def _die_with_parent():
    """Run in the child before exec: SIGKILL it when the demo dies (Linux)."""
    try:
        import ctypes
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except Exception:  # noqa: BLE001 - not Linux: the finally-block cleanup still applies
        pass


class Child:
    """One child process with its log file."""

    def __init__(self, name, argv, env, log_dir, *, pipe_stdout=False):
        self.name = name
        self.log_path = Path(log_dir) / f'{name}.log'
        self._log = open(self.log_path, 'w')
        self.popen = subprocess.Popen(
            argv, env=env, stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE if pipe_stdout else self._log,
            stderr=self._log, text=True, start_new_session=True,
            preexec_fn=_die_with_parent if sys.platform.startswith('linux') else None)
        self.lines = queue.Queue()
        self.killed = False
        if pipe_stdout:
            threading.Thread(target=self._read, daemon=True).start()

    @property
    def pid(self):
        """Process id."""
        return self.popen.pid

    def _read(self):
        for line in self.popen.stdout:
            self.lines.put(line.rstrip('\n'))
        self.lines.put(None)

    def alive(self):
        """Whether the process is still running."""
        return self.popen.poll() is None

    def interrupt(self):
        """Send SIGINT where the process still runs (the first half of :meth:`stop`)."""
        if self.popen.poll() is None:
            try:
                self.popen.send_signal(signal.SIGINT)
            except ProcessLookupError:
                pass

    def stop(self, timeout_s=STOP_TIMEOUT_S, deadline=None):
        """
        SIGINT, then SIGKILL after ``timeout_s`` [s] (or at ``deadline``); return the exit code.

        ``deadline`` (``time.monotonic()``) is shared by children stopped together.
        """
        if self.popen.poll() is None:
            self.interrupt()
            wait_s = timeout_s if deadline is None else max(deadline - time.monotonic(), 0.1)
            try:
                self.popen.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                self.killed = True
                self.popen.kill()
                self.popen.wait(timeout=timeout_s)
        self._log.close()
        return self.popen.returncode

    def tail(self, n=15):
        """Last ``n`` lines of the child's log."""
        try:
            lines = self.log_path.read_text(errors='replace').splitlines()
        except OSError:
            return ''
        return '\n'.join(f'    {ln}' for ln in lines[-n:])


class Probe:
    """
    A small ROS node of the demo's own (own Context) that watches the graph.

    Used as a context manager; every wait is bounded and fails with the
    children's log tails.

    """

    def __init__(self, namespace, env):
        from diagnostic_msgs.msg import DiagnosticArray
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from ..ros.qos import DIAGNOSTICS_QOS
        self._rclpy = rclpy
        self.namespace = namespace
        self.context = rclpy.context.Context()
        # no rclpy signal handlers: the demo takes its stop signals itself (run_demo)
        rclpy.init(context=self.context, domain_id=int(env['ROS_DOMAIN_ID']),
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('cdpm_demo_probe', namespace=namespace,
                                      context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.monitor_matched = 0
        self._status_name = f'{namespace}/accuracy_monitor: fused pose vs ground truth'
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      DIAGNOSTICS_QOS)

    def _on_diagnostics(self, msg):
        for st in msg.status:
            if st.name == self._status_name:
                for kv in st.values:
                    if kv.key == 'n':
                        self.monitor_matched = int(kv.value)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)

    def wait(self, predicate, what, children, timeout_s):
        """Spin until ``predicate()``; DemoError if a child dies or after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for c in children:
                if not c.alive():
                    raise DemoError(f'{c.name} exited with code {c.popen.returncode} '
                                    f'while starting:\n{c.tail()}')
            if predicate():
                return
            self.executor.spin_once(timeout_sec=0.05)
        raise DemoError(f'{what} not seen after {timeout_s:.0f} s:\n'
                        + '\n'.join(f'  {c.name}:\n{c.tail()}' for c in children))

    def consumers_up(self):
        """Whether fusion and monitor subscribe to the sensors and the pose is published."""
        ns, n = self.namespace, self.node
        return (n.count_subscribers(f'{ns}/cable_lengths') >= 2
                and n.count_subscribers(f'{ns}/cable_angles') >= 2
                and n.count_publishers(f'{ns}/pose') >= 1
                and n.count_subscribers(f'{ns}/pose') >= 1)


def run_demo(*, duration_s, geometry_file, rate_hz=200.0, seed=1, trajectory='lissajous',
             faults='', domain_id=None, fusion_module='cdpm_fk.ros.fusion_node', out=sys.stdout):
    """
    Run the demo; return ``(exit_code, summary)``; children are always stopped.

    Parameters
    ----------
    duration_s : float [s]
        Simulated run time after everything is up.
    geometry_file : str or Path
        Robot YAML for all three nodes.
    rate_hz : float [Hz]
        Sensor rate.
    seed : int
        Simulator seed.
    trajectory : str
        Simulator trajectory (docs/simulation.md).
    faults : str
        Simulator faults separated by ``;`` (docs/simulation.md).
    domain_id : int, optional
        ROS domain (default ``$ROS_DOMAIN_ID``, else 61).
    fusion_module : str
        Module run as the fusion node (``python -m``), for trying alternatives.
    out : file
        Where the live lines and the table go.

    Returns
    -------
    tuple of (int, dict or None)

    """
    from ..ros.accuracy_monitor import format_summary

    env = child_env(domain_id=domain_id)
    Path(env['ROS_LOG_DIR']).mkdir(parents=True, exist_ok=True)
    namespace = f'/cdpm_demo_{os.getpid()}'
    py = sys.executable
    children = []
    summary = None
    interrupted = False
    # SIGINT too, explicitly: a process started with SIGINT ignored (inherited, e.g. from
    # a parent that stopped a node in-process) would otherwise run on through a Ctrl-C
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM,
                                                       signal.SIGHUP)}

    def on_term(signum, frame):
        raise KeyboardInterrupt

    for sig in previous:
        signal.signal(sig, on_term)
    # ... and not blocked (a blocked mask is inherited through exec as well)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, list(previous))
    with tempfile.TemporaryDirectory(prefix='cdpm_demo_') as tmp:
        summary_file = Path(tmp) / 'summary.json'
        ros_args = ['--ros-args', '-r', f'__ns:={namespace}',
                    '-p', f'geometry_file:={geometry_file}']
        try:
            print(f'cdpm_fk demo: {geometry_file}, {duration_s:g} s at {rate_hz:g} Hz, '
                  f'trajectory {trajectory!r}, seed {seed}; ROS_DOMAIN_ID='
                  f'{env["ROS_DOMAIN_ID"]}, namespace {namespace}', file=out, flush=True)
            # the monitor logs its live lines through the ROS logger: to stdout, bare
            monitor_env = dict(env, RCUTILS_LOGGING_USE_STDOUT='1',
                               RCUTILS_CONSOLE_OUTPUT_FORMAT='{message}')
            monitor = Child('accuracy_monitor',
                            [py, '-m', 'cdpm_fk.ros.accuracy_monitor'] + ros_args
                            + ['-p', f'summary_file:={summary_file}', '-p', 'print_period_s:=1.0',
                               '-p', 'diagnostics_period_s:=0.25'],
                            monitor_env, tmp, pipe_stdout=True)
            children.append(monitor)
            fusion = Child('fusion_node', [py, '-m', fusion_module] + ros_args, env, tmp)
            children.append(fusion)
            for c in children:
                print(f'  started {c.name} (pid {c.pid})', file=out, flush=True)
            with Probe(namespace, env) as probe:
                probe.wait(probe.consumers_up, 'fusion_node and accuracy_monitor', children,
                           STARTUP_TIMEOUT_S)
                sim_args = ['-p', f'rate_hz:={float(rate_hz)}', '-p', f'seed:={int(seed)}',
                            '-p', f'trajectory:={trajectory}']
                if faults:
                    sim_args += ['-p', f'faults:={faults}']
                sim = Child('sim_sensor_node', [py, '-m', 'cdpm_fk.ros.sim_sensor_node']
                            + ros_args + sim_args, env, tmp)
                children.append(sim)
                print(f'  started {sim.name} (pid {sim.pid})', file=out, flush=True)
                # the clock starts at the monitor's first matched pose/ground_truth
                # pair: DDS matching of the new simulator to the fusion node and to
                # the monitor can take seconds (seen with fusion_node's EventsExecutor)
                probe.wait(lambda: probe.monitor_matched > 0,
                           'a fused pose matched to ground truth at the accuracy monitor',
                           children, STARTUP_TIMEOUT_S)
            while not monitor.lines.empty():        # drop the 'waiting' lines of start-up
                monitor.lines.get_nowait()
            print('  running; live figures once per second:', file=out, flush=True)
            t_end = time.monotonic() + duration_s
            while True:
                for c in children:
                    if not c.alive():
                        raise DemoError(f'{c.name} exited early with code '
                                        f'{c.popen.returncode}:\n{c.tail()}')
                remaining = t_end - time.monotonic()
                if remaining <= 0:
                    break
                try:
                    line = monitor.lines.get(timeout=min(remaining, 0.5))
                except queue.Empty:
                    continue
                if line:
                    print(f'  {line}', file=out, flush=True)
        except KeyboardInterrupt:
            interrupted = True
            print('  interrupted: stopping', file=out, flush=True)
        except DemoError as e:
            _stop_all(children)
            print(f'cdpm_fk demo: error: {e}', file=out, flush=True)
            return 1, None
        finally:
            codes = _stop_all(children)
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        failed = [f'{c.name} did not stop within {STOP_TIMEOUT_S:g} s of SIGINT (killed)'
                  if c.killed else f'{c.name} exited with code {codes[c.name]}'
                  for c in children if c.killed or codes[c.name] not in (0, -signal.SIGINT, 130)]
        if summary_file.is_file():
            summary = json.loads(summary_file.read_text())
        if summary is None:
            print('cdpm_fk demo: error: the accuracy monitor wrote no summary:\n'
                  + (children[0].tail() if children else ''), file=out, flush=True)
            return (130 if interrupted else 1), None
        print('', file=out)
        print(format_summary(summary), file=out, flush=True)
        if failed:
            print(f'cdpm_fk demo: error: {", ".join(failed)}', file=out, flush=True)
            return 1, summary
        if interrupted:
            return 130, summary
        if not summary['fused']['n']:
            print('cdpm_fk demo: error: no fused pose matched the ground truth', file=out,
                  flush=True)
            return 1, summary
        return 0, summary


def _stop_all(children):
    """
    Stop the producers (sim and fusion) together, then the monitor; return the exit codes.

    The producers get one SIGINT each at once and share one deadline, so a slow
    shutdown (a loaded machine) costs ``STOP_TIMEOUT_S`` once, not per child;
    the monitor is stopped last, after the poses it counts have stopped.
    """
    producers = [c for c in children if c.name in ('sim_sensor_node', 'fusion_node')]
    others = [c for c in children if c not in producers]
    codes = {}
    for group in (producers, others):
        for c in group:
            c.interrupt()
        deadline = time.monotonic() + STOP_TIMEOUT_S
        for c in group:
            codes[c.name] = c.stop(deadline=deadline)
    return codes


def main(argv=None):
    """Command line: ``python -m cdpm_fk.tools.demo --duration 20 [--geometry-file F]``."""
    parser = argparse.ArgumentParser(
        prog='python -m cdpm_fk.tools.demo',
        description='Simulated sensors + fusion_node + accuracy_monitor, with live '
                    'figures and a final table (RMS error vs Cramer-Rao bound).')
    parser.add_argument('--duration', type=float, default=20.0, help='run time [s]')
    parser.add_argument('--geometry-file', default='', help='robot YAML (default: the '
                        "package's default robot)")
    parser.add_argument('--rate-hz', type=float, default=200.0, help='sensor rate [Hz]')
    parser.add_argument('--seed', type=int, default=1, help='simulator seed')
    parser.add_argument('--trajectory', default='lissajous',
                        help='simulator trajectory, e.g. "circle radius_m=0.3"')
    parser.add_argument('--faults', default='',
                        help='simulator faults separated by ";" (docs/simulation.md)')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS domain id (default $ROS_DOMAIN_ID, else 61)')
    parser.add_argument('--fusion-module', default='cdpm_fk.ros.fusion_node',
                        help='module run as the fusion node (python -m), to compare '
                             'implementations (default cdpm_fk.ros.fusion_node)')
    args = parser.parse_args(argv)
    if not args.duration > 0:
        parser.error('--duration must be > 0')
    try:
        found = importlib.util.find_spec(args.fusion_module) is not None
    except ImportError:
        found = False
    if not found:
        print(f'cdpm_fk demo: error: the fusion node module {args.fusion_module!r} '
              f'(cdpm_fk/ros/fusion_node.py) is not in this checkout yet; the demo needs it',
              file=sys.stderr)
        return 1
    from ..core.geometry import default_geometry_file, Geometry
    from ..sim.simulation import parse_faults, parse_trajectory
    geometry_file = args.geometry_file or str(default_geometry_file())
    try:
        g = Geometry.from_yaml(geometry_file)
        parse_trajectory(args.trajectory, g)
        parse_faults(args.faults, g)
    except ValueError as e:
        print(f'cdpm_fk demo: error: {e}', file=sys.stderr)
        return 2
    code, _ = run_demo(duration_s=args.duration, geometry_file=os.path.abspath(geometry_file),
                       rate_hz=args.rate_hz, seed=args.seed, trajectory=args.trajectory,
                       faults=args.faults, domain_id=args.domain_id,
                       fusion_module=args.fusion_module)
    return code


if __name__ == '__main__':
    sys.exit(main())
