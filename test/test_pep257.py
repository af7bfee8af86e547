"""Lint: docstring style in the ament style (ament_pep257)."""

import pytest


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    from ament_pep257.main import main
    rc = main(argv=['.', 'test'])
    assert rc == 0, 'Found code style errors / warnings'
