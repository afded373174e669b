"""Style of the whole code base: flake8 (99 columns, single quotes) and pep257 (numpy)."""

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
PATHS = [str(p) for p in sorted((ROOT / 'src').glob('*/*')) if p.is_dir() and
         p.name not in ('resource', 'msg', 'srv')] + [str(ROOT / 'tests'), str(ROOT / 'tools')]


def test_flake8():
    """flake8 with the project's setup.cfg finds nothing."""
    result = subprocess.run([sys.executable, '-m', 'flake8', '--config', str(ROOT / 'setup.cfg'),
                             *PATHS], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stdout + result.stderr


def test_pep257():
    """pydocstyle (numpy convention, the ament_pep257 rules) finds nothing."""
    result = subprocess.run([sys.executable, '-m', 'pydocstyle', '--config',
                             str(ROOT / 'setup.cfg'), *PATHS],
                            capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
