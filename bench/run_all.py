#!/usr/bin/env python3
"""
Run every benchmark and combine the reports into <out>/benchmarks.md.

Runs ``bench/bench_solvers.py --out <out>/bench_solvers.md``,
``bench/bench_node.py --out <out>/bench_node.md``, the randomized check against an
independent ML solver (``bench/harness.py --problems 3000``, 300 with
``--quick``), the bag replay throughput (``bench/bench_replay.py``: 100 000
samples, 5 rounds; 10 000 samples, 2 rounds with ``--quick``) and the compile
benchmark (``bench/bench_compile.py --rounds 1``),
each as a subprocess with this interpreter, then writes ``<out>/benchmarks.md``
with their reports and the commands, and appends the committed soak report
(``docs/soak.md``, made by ``bench/soak.py --duration-s 600 --out docs/soak.md``:
ten minutes, so it is not rerun here).  Usage: ``python bench/run_all.py [--quick] [--out DIR]``.

``<out>`` is ``build/bench`` (ignored by git) unless given, so a quick or trial
run never overwrites the committed results; ``make bench`` passes ``--out docs``.
"""

import argparse
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: Where a run writes unless told (``--out``): not docs/, which holds the full results.
DEFAULT_OUT = ROOT / 'build' / 'bench'


def run(script, out, extra):
    """Run one benchmark script; return (command string, return code, seconds)."""
    cmd = [sys.executable, str(ROOT / 'bench' / script), '--out', str(out)] + extra
    shown = ' '.join(['python', f'bench/{script}', '--out', str(out.relative_to(ROOT))
                      if out.is_relative_to(ROOT) else str(out)] + extra)
    print(f'$ {shown}', flush=True)
    t0 = time.perf_counter()
    rc = subprocess.call(cmd, cwd=ROOT)
    return shown, rc, time.perf_counter() - t0


def parse_args(argv=None):
    """Parse the command line; ``out`` is a resolved Path."""
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='pass --quick to the benchmarks')
    ap.add_argument('--out', '--docs', dest='out', type=Path, default=DEFAULT_OUT,
                    help='output folder (default: build/bench, ignored by git; the '
                         'committed results: --out docs, as make bench does)')
    args = ap.parse_args(argv)
    args.out = args.out.resolve()
    return args


#: the benchmarks run_all runs, in order: (script, report file, section title)
BENCHMARKS = (('bench_solvers.py', 'bench_solvers.md', 'Solvers'),
              ('bench_node.py', 'bench_node.md', 'Node'),
              ('harness.py', 'harness.md', 'Never confidently wrong'),
              ('bench_replay.py', 'bench_replay.md', 'Bag replay'),
              ('bench_compile.py', 'bench_compile.md', 'Compilation'))


def script_args(script, quick):
    """Return the extra command-line arguments run_all gives ``script``."""
    return {'harness.py': ['--problems', '300' if quick else '3000'],
            'bench_replay.py': ['--samples', '10000', '--rounds', '2'] if quick else [],
            'bench_compile.py': ['--rounds', '1']}.get(script, ['--quick'] if quick else [])


def main(argv=None):
    """Command line entry point."""
    args = parse_args(argv)
    docs = args.out
    docs.mkdir(parents=True, exist_ok=True)
    sections, failed = [], []
    for script, name, title in BENCHMARKS:
        if not (ROOT / 'bench' / script).is_file():
            sections.append((title, None, f'`bench/{script}` is not in the repository yet.'))
            continue
        out = docs / name
        shown, rc, dt = run(script, out, script_args(script, args.quick))
        if rc != 0:
            failed.append(script)
            body = f'`{shown}` failed (exit code {rc}) after {dt:.0f} s.'
        else:
            body = out.read_text() if out.is_file() else f'`{shown}` wrote no report.'
        sections.append((title, shown, body))
    write_report(docs, sections, args.quick)
    return 1 if failed else 0


def write_report(docs, sections, quick):
    """Write ``<docs>/benchmarks.md``: the commands, each report, the committed soak report."""
    soak = ROOT / 'docs' / 'soak.md'
    if soak.is_file():           # 10 minutes: not rerun here (bench/soak.py regenerates it)
        sections = list(sections) + [('Soak', None, soak.read_text())]
    lines = ['# Benchmarks', '',
             'Regenerate with `make bench` (= `python bench/run_all.py'
             + (' --quick' if quick else '') + ' --out '
             + (str(docs.relative_to(ROOT)) if docs.is_relative_to(ROOT) else str(docs))
             + '`), which runs:', '']
    lines += [f'- `{shown}`' for _, shown, _ in sections if shown]
    for title, shown, body in sections:
        text = body.strip()
        if text.startswith('# '):                          # demote the report's headings
            text = '\n'.join(('#' + ln) if ln.startswith('#') else ln
                             for ln in text.splitlines())
        else:
            text = f'## {title}\n\n{text}'
        lines += ['', text]
    (docs / 'benchmarks.md').write_text('\n'.join(lines) + '\n')
    print(f'wrote {docs / "benchmarks.md"}')


if __name__ == '__main__':
    sys.exit(main())
