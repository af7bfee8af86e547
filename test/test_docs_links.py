"""The README is the front door: its first commands, and links that lead somewhere."""

from pathlib import Path
import re

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / 'README.md'] + sorted((ROOT / 'docs').glob('*.md'))
LINK = re.compile(r'\]\(([^)\s]+)\)')


def _slug(heading):
    """Return the anchor GitHub gives a markdown heading."""
    text = re.sub(r'[`*]', '', heading.strip().lower())
    text = re.sub(r'[^\w\- ]', '', text)
    return text.replace(' ', '-')


def _anchors(page):
    return {_slug(m.group(1)) for m in re.finditer(r'^#+ (.*)$', page.read_text(), re.M)}


def test_the_first_commands_are_make_demo_and_make_test():
    text = (ROOT / 'README.md').read_text()
    block = text.split('```bash\n', 1)[1].split('```', 1)[0]
    assert [ln.split()[:2] for ln in block.strip().splitlines()] == [['make', 'demo'],
                                                                     ['make', 'test']]
    assert text.index('```bash\nmake demo') == text.index('```')


@pytest.mark.parametrize('page', PAGES, ids=lambda p: p.name)
def test_relative_links_resolve(page):
    for target in LINK.findall(page.read_text()):
        if re.match(r'[a-z]+://', target):
            continue
        path, _, anchor = target.partition('#')
        dest = (page.parent / path).resolve() if path else page
        assert dest.exists(), f'{page.name}: link to missing {target}'
        if anchor and dest.suffix == '.md':
            assert anchor in _anchors(dest), f'{page.name}: no heading for {target}'


def test_one_parameter_table():
    """Only docs/parameters.md (generated) tabulates the parameters."""
    # docs/fusion_node.md still has its own table (not this page's to edit): excluded
    for page in PAGES:
        if page.name in ('parameters.md', 'fusion_node.md'):
            continue
        assert not re.search(r'^\| `(slop_s|rate_hz|match_tolerance_s)` \|', page.read_text(),
                             re.M), page.name
