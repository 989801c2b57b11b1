"""
The node's layers point one way, read from the source files (no import is run).

``ros.node`` assembles the parts, which use the store, which uses the core; nothing imports back
up.

Layers, top down: ``pose_interp.ros.node`` > the other ``pose_interp.ros`` modules >
``pose_interp.serving`` > ``pose_interp.store`` > ``pose_interp.config`` >
``pose_interp.time_policy`` > ``pose_interp.core``.
"""

from __future__ import annotations

import ast
from pathlib import Path
import sys

import pytest
from test_core_purity import _imported_modules, _imports_in_source

PACKAGE = Path(__file__).resolve().parents[1] / 'pose_interp'
NODE_MODULE = 'pose_interp.ros.node'
ROS_PREFIXES = ('rclpy', 'rcl_interfaces', 'builtin_interfaces', 'std_msgs', 'std_srvs',
                'geometry_msgs', 'nav_msgs', 'sensor_msgs', 'diagnostic_msgs', 'tf2_msgs',
                'pose_interp_interfaces', 'launch', 'launch_ros', 'ament_index_python')


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix('')
    parts = rel.parts[:-1] if rel.name == '__init__' else rel.parts
    return '.'.join(parts)


def _imports(path: Path) -> list[str]:
    return [module for _, module in _imported_modules(path)]


def _is_under(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + '.')


def _is_ros(module: str) -> bool:
    return any(_is_under(module, prefix) for prefix in ROS_PREFIXES)


def _package_files(folder: str = '') -> list[Path]:
    return sorted((PACKAGE / folder).rglob('*.py'))


def test_the_store_imports_no_ros_and_nothing_above_it():
    allowed_own = ('pose_interp.core', 'pose_interp.config', 'pose_interp.time_policy')
    for module in _imports(PACKAGE / 'store.py'):
        top = module.split('.')[0]
        if top in sys.stdlib_module_names or top in ('__future__', 'numpy'):
            continue
        assert any(_is_under(module, own) for own in allowed_own), (
            f'pose_interp/store.py imports {module}: it may use only the standard library, '
            f'numpy, {", ".join(allowed_own)}')


@pytest.mark.parametrize('path', _package_files(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_module_imports_the_node_that_assembles_the_parts(path):
    if _module_name(path) == NODE_MODULE:
        pytest.skip('the node itself')
    assert not [m for m in _imports(path) if _is_under(m, NODE_MODULE)], (
        f'{path.relative_to(PACKAGE)} imports {NODE_MODULE}: the parts take the node as an '
        f'argument instead')


@pytest.mark.parametrize('folder', ['core', 'io'])
def test_core_and_io_import_neither_ros_nor_the_node_side(folder):
    bad = [f'{path.relative_to(PACKAGE)}: {module}' for path in _package_files(folder)
           for module in _imports(path)
           if _is_ros(module) or _is_under(module, 'pose_interp.ros')
           or _is_under(module, 'pose_interp.store') or _is_under(module, 'pose_interp.cli')]
    assert not bad, f'pose_interp/{folder} must stay free of ROS and of the node: {bad}'


def test_ros_parts_use_no_private_name_of_another_module():
    bad = []
    for path in [*_package_files('ros'), PACKAGE / 'store.py', PACKAGE / 'serving.py']:
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
            if isinstance(node, ast.ImportFrom) and (node.module or '').startswith('pose_interp'):
                bad += [f'{path.name}: {node.module}.{a.name}' for a in node.names
                        if a.name.startswith('_')]
    assert not bad, f'private names imported across modules: {bad}'


def test_the_checks_see_a_violation():
    # The walker resolves relative imports, so a part reaching up is caught however written.
    modules = [m for _, m in _imports_in_source(
        'def f():\n    from .node import PoseInterpNode\nimport rclpy\n', 'pose_interp.ros',
        'probe')]
    assert any(_is_under(m, NODE_MODULE) for m in modules)
    assert any(_is_ros(m) for m in modules)
