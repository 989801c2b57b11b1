"""pose_interp/core imports only the standard library, numpy, scipy and pose_interp.core."""

from __future__ import annotations

import ast
from pathlib import Path
import sys

import pytest

CORE = Path(__file__).resolve().parents[1] / 'pose_interp' / 'core'
ALLOWED_THIRD_PARTY = {'numpy', 'scipy'}
ALLOWED_OWN_PREFIX = 'pose_interp.core'


def _core_files() -> list[Path]:
    return sorted(CORE.rglob('*.py'))


def _package_of(path: Path) -> str:
    rel = path.relative_to(CORE.parent.parent).with_suffix('')
    # A module's package is its folder; a package's __init__ is its own package's folder too.
    return '.'.join(rel.parts[:-1])


def _imported_modules(path: Path) -> list[tuple[int, str]]:
    """Absolute module names imported anywhere in a core file (function bodies included)."""
    return _imports_in_source(path.read_text(encoding='utf-8'), _package_of(path), str(path))


def _imports_in_source(source: str, package: str, filename: str) -> list[tuple[int, str]]:
    tree = ast.parse(source, filename=filename)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')
                base = base[:len(base) - (node.level - 1)]
                module = '.'.join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ''
            found.append((node.lineno, module))
        elif (isinstance(node, ast.Call) and isinstance(node.func, (ast.Name, ast.Attribute))
              and getattr(node.func, 'attr', getattr(node.func, 'id', '')) in (
                  'import_module', '__import__')
              and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str) and not node.args[0].value.startswith('.')):
            found.append((node.lineno, node.args[0].value))
    return found


def _allowed(module: str) -> bool:
    top = module.split('.')[0]
    if top in sys.stdlib_module_names or top == '__future__':
        return True
    if top in ALLOWED_THIRD_PARTY:
        return True
    return module == ALLOWED_OWN_PREFIX or module.startswith(ALLOWED_OWN_PREFIX + '.')


def test_core_has_files():
    files = _core_files()
    assert CORE / 'so3.py' in files and CORE / 'errors.py' in files


@pytest.mark.parametrize('path', _core_files(), ids=lambda p: str(p.relative_to(CORE)))
def test_core_imports_are_pure(path):
    bad = [f'{path.name}:{line}: {module}' for line, module in _imported_modules(path)
           if not _allowed(module)]
    assert not bad, f'pose_interp/core may import only stdlib, numpy, scipy: {bad}'


def test_checker_catches_violations():
    # The walker sees imports at any depth, relative ones resolved, and dynamic ones.
    source = (
        'import os\n'
        'def f():\n'
        '    import rclpy\n'
        '    from rosbags.highlevel import AnyReader\n'
        '    from .. import so3\n'
        '    from ...io import trajectory_files\n'
        "    importlib.import_module('matplotlib.pyplot')\n"
    )
    modules = [m for _, m in _imports_in_source(source, 'pose_interp.core.methods', 'probe')]
    assert sorted(modules) == sorted(['os', 'rclpy', 'rosbags.highlevel', 'pose_interp.core',
                                      'pose_interp.io', 'matplotlib.pyplot'])
    assert sorted(m for m in modules if not _allowed(m)) == sorted(
        ['rclpy', 'rosbags.highlevel', 'pose_interp.io', 'matplotlib.pyplot'])


def test_public_api_at_the_top_is_cheap_and_complete():
    """``import pose_interp`` loads neither rclpy nor numpy; the top names are the core's."""
    import subprocess

    code = (
        'import sys, pose_interp\n'
        'heavy = sorted(m for m in ("rclpy", "numpy", "scipy") if m in sys.modules)\n'
        'from pose_interp import PoseSpline, average_rotations, average_poses, OK, IN_GAP\n'
        'from pose_interp import EXTRAPOLATED, OUT_OF_RANGE, NO_DATA, status_name\n'
        'from pose_interp.core.spline import PoseSpline as S\n'
        'from pose_interp.core.averaging import average_poses as ap, average_rotations as ar\n'
        'assert PoseSpline is S and average_poses is ap and average_rotations is ar\n'
        'assert "rclpy" not in sys.modules\n'
        'print(heavy, status_name(OK), status_name(IN_GAP))\n'
    )
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == '[] OK IN_GAP'


def test_core_package_lists_what_it_offers():
    import pose_interp.core as core

    for name in core.__all__:
        assert getattr(core, name) is not None, name
    with pytest.raises(AttributeError, match='no_such_name'):
        core.no_such_name  # noqa: B018
