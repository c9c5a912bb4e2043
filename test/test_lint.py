"""ament_flake8 and ament_pep257, as in a Jazzy ament_python package."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PATHS = [str(ROOT / p)
         for p in ('fpm_guard', 'test', 'bench', 'launch', 'setup.py')]


@pytest.mark.linter
def test_flake8():
    """Run the ament flake8 configuration over the package."""
    from ament_flake8.main import main_with_errors
    rc, errors = main_with_errors(argv=PATHS)
    assert rc == 0, f'{len(errors)} flake8 errors:\n' + '\n'.join(errors)


@pytest.mark.linter
def test_pep257():
    """Docstrings, numpy convention."""
    # numpydoc (STYLE.md) puts the summary on the first line, which the
    # 'ament' preset (D213) forbids: check the numpy convention instead,
    # with ament's own exemptions for missing docstrings (D100-D107).
    from ament_pep257.main import main
    argv = ['--convention', 'numpy', '--add-ignore', 'D100', 'D101', 'D102',
            'D103', 'D104', 'D105', 'D106', 'D107', '--'] + PATHS
    assert main(argv=argv) == 0, 'pep257 errors (see output)'
