"""
Two SIGINTs milliseconds apart to the three nodes, as ``timeout -s INT ros2 launch`` does.

Shared by ``test/test_shutdown.py`` (a few runs) and ``bench/double_sigint.py``
(50 runs per node).  One run starts sim_sensor_node, fusion_node and
accuracy_monitor as ``python -m`` processes in one namespace (what
``launch/sim.launch.py`` starts), waits until data flows end to end (the
monitor logs a live line with matched poses), then sends each process SIGINT,
and a second SIGINT ``gap_s`` later (the group signal of ``timeout`` plus the
one launch forwards), and checks every exit: code 0, no ``Traceback``, no
``Fatal Python error``, no ``[FATAL]``, no ``terminate called``, and the
monitor's summary table; a teardown the shutdown watchdog had to end is
reported as ``forced``.  ``hog`` processes (``while True: pass``) load the CPU.
"""

import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time

REPO = Path(__file__).resolve().parent.parent
NODES = ('sim_sensor_node', 'fusion_node', 'accuracy_monitor')
#: The line of a shutdown ended by the watchdog (cdpm_fk.ros.spinning).
WATCHDOG_MARKER = 'shutdown watchdog:'
BAD_MARKERS = ('Traceback', 'Fatal Python error', '[FATAL]', 'terminate called')
#: A line of the monitor's final summary table.
SUMMARY_MARKER = 'fused poses matched of'
#: What each node logs once it is running (the monitor: a live line with matched poses).
READY_MARKERS = {'sim_sensor_node': 'simulating', 'fusion_node': 'fusing',
                 'accuracy_monitor': ' poses '}


def start_hogs(n):
    """Start ``n`` CPU hogs (busy Python loops); stop them with :func:`stop_hogs`."""
    return [subprocess.Popen([sys.executable, '-c', 'while True: pass']) for _ in range(n)]


def stop_hogs(hogs):
    """Kill the hogs started by :func:`start_hogs`."""
    for h in hogs:
        h.kill()
    for h in hogs:
        h.wait(timeout=10)


def _dump_stacks(proc, log):
    """Append the C and Python stacks of a hung ``proc`` to ``log`` (gdb where installed)."""
    gdb = shutil.which('gdb')
    if gdb is None:
        return
    try:
        r = subprocess.run([gdb, '-p', str(proc.pid), '-batch', '-ex', 'thread apply all bt',
                            '-ex', 'thread apply all py-bt'], capture_output=True, text=True,
                           timeout=60)
        text = r.stdout + r.stderr
    except (OSError, subprocess.TimeoutExpired) as e:
        text = f'gdb failed: {e}'
    with open(log, 'a') as f:
        f.write('\n=== stacks of the hung process (gdb) ===\n' + text)


def run_once(env, workdir, namespace, *, gap_s=0.002, ready_timeout_s=60.0,
             exit_timeout_s=20.0):
    """
    Start the three nodes, wait for data, send two SIGINTs ``gap_s`` apart to each.

    Returns
    -------
    dict
        node name -> ``{'rc': int, 'problems': [str], 'output': str}``; a node
        that was not ready within ``ready_timeout_s`` gets the problem
        ``'not ready'`` (the signals are sent anyway).

    """
    workdir = Path(workdir)
    geometry = REPO / 'config' / 'default_robot.yaml'
    common = ['--ros-args', '-r', f'__ns:={namespace}', '-p', f'geometry_file:={geometry}',
              '-r', f'/diagnostics:={namespace}/diagnostics']
    extra = {'sim_sensor_node': ['-p', 'rate_hz:=200.0'],
             'fusion_node': [],
             'accuracy_monitor': ['-p', 'print_period_s:=0.2']}
    module = {'sim_sensor_node': 'cdpm_fk.ros.sim_sensor_node',
              'fusion_node': 'cdpm_fk.ros.fusion_node',
              'accuracy_monitor': 'cdpm_fk.ros.accuracy_monitor'}
    procs, logs = {}, {}
    for name in NODES:
        logs[name] = workdir / f'{name}.log'
        with open(logs[name], 'w') as log:
            procs[name] = subprocess.Popen(
                [sys.executable, '-m', module[name]] + common + extra[name], env=env,
                stdout=log, stderr=subprocess.STDOUT, cwd=str(workdir))
    ready = {}
    deadline = time.monotonic() + ready_timeout_s
    try:
        while time.monotonic() < deadline and len(ready) < len(NODES):
            for name in NODES:
                if name not in ready and READY_MARKERS[name] in logs[name].read_text(
                        errors='replace'):
                    ready[name] = True
            if any(p.poll() is not None for p in procs.values()):
                break
            time.sleep(0.05)
        for p in procs.values():            # first SIGINT to all, as a process-group signal
            if p.poll() is None:
                os.kill(p.pid, signal.SIGINT)
        time.sleep(gap_s)
        for p in procs.values():            # the second one, launch forwarding its own
            if p.poll() is None:
                os.kill(p.pid, signal.SIGINT)
        results = {}
        for name, p in procs.items():
            try:
                rc = p.wait(timeout=exit_timeout_s)
            except subprocess.TimeoutExpired:
                _dump_stacks(p, logs[name])
                p.kill()
                p.wait(timeout=10)
                rc = 'hung'
            results[name] = {'rc': rc}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    for name in NODES:
        out = logs[name].read_text(errors='replace')
        problems = [] if name in ready else ['not ready']
        if results[name]['rc'] != 0:
            problems.append(f'exit code {results[name]["rc"]}')
        problems += [f'{m!r} in the output' for m in BAD_MARKERS if m in out]
        if name == 'accuracy_monitor' and SUMMARY_MARKER not in out:
            problems.append('no summary')
        # a teardown ended by the shutdown watchdog with exit 0: not a problem (the
        # node was finished), but counted and shown
        results[name].update(problems=problems, output=out, forced=WATCHDOG_MARKER in out)
    return results
