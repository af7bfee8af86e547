"""A quick run of the study or the benchmarks does not overwrite the committed results."""

import importlib.util
import json
from pathlib import Path
import subprocess

import pytest

from cdpm_fk.tools import evaluate

ROOT = Path(__file__).resolve().parent.parent


def _run_all():
    spec = importlib.util.spec_from_file_location('run_all', ROOT / 'bench' / 'run_all.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _ignored(path):
    rc = subprocess.call(['git', 'check-ignore', '-q', str(path)], cwd=ROOT)
    if rc == 128:
        pytest.skip('not a git checkout')
    return rc == 0


@pytest.mark.parametrize('argv', [['--quick'], []])
def test_evaluate_writes_under_build_unless_told(argv):
    out = Path(evaluate.parse_args(argv).out)
    assert out == Path('build') / 'eval'
    assert _ignored(ROOT / out / 'eval_results.md')
    assert Path(evaluate.parse_args(argv + ['--out', 'docs']).out) == Path('docs')


@pytest.mark.parametrize('argv', [['--quick'], []])
def test_run_all_writes_under_build_unless_told(argv):
    run_all = _run_all()
    out = run_all.parse_args(argv).out
    assert out == ROOT / 'build' / 'bench'
    assert _ignored(out / 'benchmarks.md')
    assert run_all.parse_args(argv + ['--out', str(ROOT / 'docs')]).out == ROOT / 'docs'


@pytest.mark.parametrize('quick', [False, True])
def test_run_all_runs_every_benchmark_and_writes_the_combined_report(
        quick, tmp_path, monkeypatch):
    """
    ``make bench``'s driver end to end, the benchmark scripts stubbed.

    Each stub writes its report; the combined report has every command and
    every report, and a failing script makes the exit code 1 and says so.
    """
    run_all = _run_all()
    calls = []

    def fake_run(script, out, extra):
        calls.append((script, list(extra)))
        if script == 'bench_replay.py':
            return f'python bench/{script}', 3, 1.0               # one benchmark fails
        out.write_text(f'# Report of {script}\n\nbody {script}\n')
        return f'python bench/{script} --out {out.name}', 0, 1.0

    monkeypatch.setattr(run_all, 'run', fake_run)
    argv = ['--out', str(tmp_path)] + (['--quick'] if quick else [])
    assert run_all.main(argv) == 1
    assert [c[0] for c in calls] == [b[0] for b in run_all.BENCHMARKS]
    assert dict(calls)['harness.py'] == ['--problems', '300' if quick else '3000']
    assert dict(calls)['bench_solvers.py'] == (['--quick'] if quick else [])
    report = (tmp_path / 'benchmarks.md').read_text()
    for script, _, _ in run_all.BENCHMARKS:
        if script != 'bench_replay.py':
            assert f'body {script}' in report and f'## Report of {script}' in report
            assert f'- `python bench/{script} --out' in report
    assert '`python bench/bench_replay.py` failed (exit code 3)' in report
    assert ('--quick --out' in report) == quick


def test_make_targets_write_the_committed_results():
    make = (ROOT / 'Makefile').read_text()
    assert '-m cdpm_fk.tools.evaluate --out docs' in make
    assert 'bench/run_all.py --out docs' in make


def test_bench_scripts_write_nothing_unless_told():
    """The single benchmarks write a report only where --out says (no default)."""
    for script in ('bench_solvers.py', 'bench_node.py', 'soak.py', 'compare_commits.py',
                   'bench_replay.py'):
        lines = [ln for ln in (ROOT / 'bench' / script).read_text().splitlines()
                 if "add_argument('--out'" in ln]
        assert len(lines) == 1, script
        assert 'default=' not in lines[0] or 'default=None' in lines[0], (script, lines[0])


def test_quick_evaluation_leaves_docs_alone(tmp_path, monkeypatch):
    """
    End to end (the quick study, planar and spatial, takes well under a minute).

    Results land in build/eval; the spatial data are the study's, not placeholders:
    the fusion on the bound with an honest covariance, the frame's lengths-only
    twins, the fault rates beside their prediction.
    """
    committed = [ROOT / 'docs' / name for name in ('eval_results.md', 'eval_spatial.md')]
    before = [(f.read_bytes(), f.stat().st_mtime_ns) for f in committed]
    monkeypatch.chdir(tmp_path)
    assert evaluate.main(['--quick', '--no-figures']) == 0
    out = tmp_path / 'build' / 'eval'
    md = (out / 'eval_results.md').read_text()
    assert md.count('--quick --out build/eval') >= 1
    assert (out / 'eval_results.json').is_file()
    assert [(f.read_bytes(), f.stat().st_mtime_ns) for f in committed] == before
    # the spatial study: its own page, linked and summarised from eval_results.md
    assert '## Spatial robots (6 DOF)' in md and '(eval_spatial.md)' in md
    spatial = (out / 'eval_spatial.md').read_text()
    for heading in ('## 1. Accuracy against the bound', '## 2. Other minima',
                    '## 3. Faults', '## Findings'):
        assert heading in spatial
    assert '| frame_8 | fusion |' in spatial and '| crane_8 | lengths only |' in spatial
    data = json.loads((out / 'eval_spatial.json').read_text())
    frame = data['robots']['config/spatial_frame_8.yaml']
    for robot in data['robots'].values():
        fusion = robot['accuracy']['fusion']
        assert fusion['valid'] == 1.0 and fusion['rows'] >= 1000
        # 1440 rows: RMS ratio sd ~ 2 %, NEES mean sd ~ 0.1, coverage sd ~ 0.6 %
        assert 0.93 < fusion['ratio_position'] < 1.07
        assert 0.93 < fusion['ratio_rotation'] < 1.07
        assert abs(fusion['nees'] - 6.0) < 0.5
        assert abs(fusion['coverage95'] - 0.95) < 0.03
        assert robot['false_alarm']['rate'] < 0.01
        for case in ('bias_5', 'bias_10', 'bias_20', 'stuck'):
            c = robot['faults'][case]
            assert abs(c['detected'] - c['predicted']) < 0.1, case
        assert robot['faults']['bias_20']['detected'] > 0.95
    # the known weakness is reported, not hidden: lengths only lands in twins on the frame
    assert frame['minima']['lengths']['distant_rate'] > 0.03
    assert frame['minima']['lengths']['track_distant_rate'] < \
        0.5 * frame['minima']['lengths']['distant_rate']
