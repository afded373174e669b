"""Rewrite the build-container include paths baked into the ros-jazzy wheels' CMake files.

The PyPI ``ros-jazzy-*`` wheels export CMake config files that name the include directories of
the container they were built in (``/opt/python/cp312-cp312/...``). CMake refuses to configure
against them ("includes non-existent path"). This script rewrites those paths to the running
interpreter's Python and numpy include directories. It is idempotent.
"""

import pathlib
import sys
import sysconfig

import numpy

BUILD_PYTHON_INCLUDE = '/opt/python/cp312-cp312/include/python3.12'
BUILD_NUMPY_INCLUDE = (
    '/opt/python/cp312-cp312/lib/python3.12/site-packages/numpy/_core/include')


def main() -> int:
    """Rewrite every ``*.cmake`` under ``<prefix>/share``; print how many files changed."""
    prefix = pathlib.Path(sys.prefix)
    python_include = sysconfig.get_paths()['include']
    numpy_include = numpy.get_include()
    changed = 0
    for path in (prefix / 'share').rglob('*.cmake'):
        text = path.read_text()
        if BUILD_PYTHON_INCLUDE not in text and BUILD_NUMPY_INCLUDE not in text:
            continue
        text = text.replace(BUILD_NUMPY_INCLUDE, numpy_include)
        text = text.replace(BUILD_PYTHON_INCLUDE, python_include)
        path.write_text(text)
        changed += 1
    print(f'fix_wheel_cmake: rewrote {changed} CMake file(s) under {prefix / "share"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
