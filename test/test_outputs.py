"""A quick run of the study or the benchmarks does not overwrite the committed results."""

import importlib.util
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
    """End to end (the quick study takes seconds): results land in build/eval."""
    committed = ROOT / 'docs' / 'eval_results.md'
    before = committed.read_bytes(), committed.stat().st_mtime_ns
    monkeypatch.chdir(tmp_path)
    assert evaluate.main(['--quick', '--no-figures']) == 0
    out = tmp_path / 'build' / 'eval'
    assert (out / 'eval_results.md').read_text().count('--quick --out build/eval') >= 1
    assert (out / 'eval_results.json').is_file()
    assert (committed.read_bytes(), committed.stat().st_mtime_ns) == before
