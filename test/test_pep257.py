"""Lint: docstring style in the ament style (ament_pep257)."""

import pytest


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    from ament_pep257.main import main
    # D417 (every parameter needs a description line) is left out: our numpydoc
    # type lines carry the shape, unit and frame, which is the description.
    rc = main(argv=['.', 'test', '--add-ignore', 'D417'])
    assert rc == 0, 'Found code style errors / warnings'
