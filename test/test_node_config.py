"""
The configuration (pose_interp.config), the shipped parameter file, and the launch file.

The config tests need no ROS; the launch test runs only where ``launch`` and ``launch_ros`` are
installed (a real Jazzy install).
"""

from __future__ import annotations

from dataclasses import FrozenInstanceError
import importlib.util
from pathlib import Path

import pytest

from pose_interp import config as cfg
from pose_interp.core.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
SHIPPED_YAML = REPO / 'config' / 'pose_interp.yaml'
LAUNCH_FILE = REPO / 'launch' / 'pose_interp.launch.py'


def test_shipped_parameter_file_loads_and_covers_every_parameter():
    import yaml
    config = cfg.load_parameter_file(SHIPPED_YAML)
    assert config.source_names == ('pose', 'odom', 'base', 'camera_in_map')
    assert config.source('base').type == 'TF' and config.source('base').topics == (
        '/tf', '/tf_static')
    assert config.source('camera_in_map').type == 'chain'
    assert config.source('camera_in_map').topics == ()
    assert config.tf_method == 'spline' and config.tf_edge_methods == ('map->odom:linear',)
    assert config.source('odom').method == 'smoothing'
    section = yaml.safe_load(SHIPPED_YAML.read_text())['pose_interp']['ros__parameters']
    flat = cfg.flatten_parameters(section)
    # every parameter of the first source, output and trigger is written out in the file
    specs = (cfg.source_parameter_specs('pose') + cfg.output_parameter_specs('pose_10hz')
             + cfg.trigger_parameter_specs('camera'))
    missing = [s.name for s in specs if s.name not in flat and s.field_name not in
               ('knot_spacing_r_s', 'knot_spacing_p_s', 'order', 'gp_noise', 'gp_qc')]
    assert not missing
    # and the values written equal the defaults, where the file says they are defaults
    for spec in cfg.source_parameter_specs('pose'):
        if spec.name in flat and spec.field_name not in ('topic',):
            assert flat[spec.name] == spec.default, spec.name


def test_defaults_and_spline_options():
    source = cfg.SourceConfig(name='gt', topic='/gt').validate()
    assert (source.method, source.window_s, source.max_gap_s, source.extrapolation,
            source.qos) == ('spline', 30.0, None, 'none', 'reliable')
    assert source.spline_options() == {'extrapolation': 'none', 'max_extrapolation_s': 0.1}
    smooth = cfg.SourceConfig(name='s', topic='/s', method='smoothing', knot_spacing_r_s=0.2,
                              max_gap_s=0.5).validate()
    assert smooth.spline_options() == {'extrapolation': 'none', 'max_extrapolation_s': 0.1,
                                       'max_gap_s': 0.5, 'knot_spacing_r_s': 0.2}
    assert cfg.SourceConfig(name='c', topic='/c', method='cumulative',
                            order=5).spline_options()['order'] == 5
    with pytest.raises(FrozenInstanceError):
        source.window_s = 1.0  # type: ignore[misc]
    assert cfg.NodeConfig().max_stamps == 100000


def test_the_core_accepts_every_spline_options_dict():
    import numpy as np

    from pose_interp.core.spline import PoseSpline
    t = np.arange(10, dtype=np.int64) * 100_000_000
    p = np.zeros((10, 3))
    q = np.tile([0.0, 0.0, 0.0, 1.0], (10, 1))
    for method in ('linear', 'spline'):
        source = cfg.SourceConfig(name='x', topic='/x', method=method, max_gap_s=1.0,
                                  extrapolation='hold', max_extrapolation_s=0.3).validate()
        spline = PoseSpline(t, p, q, method=source.method, **source.spline_options())
        assert spline.max_extrapolation_s == pytest.approx(0.3)


@pytest.mark.parametrize('params, name', [
    ({'sources': ['a'], 'a.topic': '/a', 'a.window_s': 'x'}, 'a.window_s'),
    ({'sources': ['a'], 'a.topic': '/a', 'a.window_s': 0.0}, 'a.window_s'),
    ({'sources': ['a'], 'a.topic': '/a', 'a.qos': 'fast'}, 'a.qos'),
    ({'sources': ['a'], 'a.topic': '/a', 'a.extrapolation': 'far'}, 'a.extrapolation'),
    ({'sources': ['a'], 'a.topic': '/a', 'a.order': 7}, 'a.order'),
    ({'sources': ['a'], 'a.topic': '/a', 'a.qos_depth': True}, 'a.qos_depth'),
    ({'sources': ['a']}, 'a.topic'),
    ({'sources': ['a'], 'a.topic': '/a', 'a.topc': '/a'}, 'a.topc'),
    ({'sources': ['a', 'a'], 'a.topic': '/a'}, "'a'"),
    ({'sources': ['1a']}, "'1a'"),
    ({'sources': ['a'], 'a.type': 'TF', 'a.parent_frame': 'x', 'a.child_frame': 'x'}, 'x'),
    ({'sources': ['a'], 'a.topic': '/a', 'triggers': ['t'], 't.source': 'a'}, 't.topic'),
    ({'sources': ['a'], 'a.topic': '/a', 'triggers': ['t'], 't.source': 'a', 't.topic': '/c',
      't.type': 'Audio'}, 't.type'),
    ({'max_stamps': 0}, 'max_stamps'),
])
def test_bad_values_name_the_parameter(params, name):
    with pytest.raises(ConfigError, match=name.replace('.', r'\.')):
        cfg.config_from_parameters(params)


def test_parameters_round_trip():
    params = {'sources': ['a', 'b'], 'a.topic': '/a', 'a.method': 'smoothing',
              'a.knot_spacing_p_s': 0.3, 'b.type': 'TF', 'b.parent_frame': 'odom',
              'b.child_frame': 'base', 'outputs': ['o'], 'o.source': 'b', 'o.rate_hz': 20.0,
              'triggers': ['t'], 't.source': 'a', 't.topic': '/cam', 't.type': 'Image'}
    config = cfg.config_from_parameters(params)
    assert cfg.config_from_parameters(cfg.config_to_parameters(config)) == config
    specs = cfg.parameter_specs(['a'], ['o'], ['t'])
    names = {s.name for s in specs}
    assert {'sources', 'a.window_s', 'o.delay_s', 't.queue_size', 'max_stamps'} <= names
    assert all(s.description for s in specs)


def test_parameter_file_errors(tmp_path):
    missing = tmp_path / 'missing.yaml'
    with pytest.raises(ConfigError, match='cannot read'):
        cfg.load_parameter_file(missing)
    other = tmp_path / 'other.yaml'
    other.write_text('some_node:\n  ros__parameters:\n    x: 1\n')
    with pytest.raises(ConfigError, match="no section for node 'pose_interp'"):
        cfg.load_parameter_file(other)
    wildcard = tmp_path / 'wild.yaml'
    wildcard.write_text('/**:\n  ros__parameters:\n    sources: [a]\n    a:\n      topic: /a\n')
    assert cfg.load_parameter_file(wildcard).source_names == ('a',)


def _launch_available() -> str:
    for module in ('launch', 'launch_ros', 'ament_index_python'):
        spec = importlib.util.find_spec(module)
        # launch/ in the repository root is a namespace package when run from there: a real
        # install has a file-backed module
        if spec is None or spec.origin in (None, 'namespace'):
            return f'{module} is not installed (it has no wheel; a Jazzy install has it)'
    return ''


@pytest.mark.skipif(bool(_launch_available()), reason=_launch_available() or 'available')
def test_launch_file_describes_the_node():
    from launch_ros.actions import Node
    spec = importlib.util.spec_from_file_location('pose_interp_launch', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    try:
        description = module.generate_launch_description()
    except Exception as err:  # the package is not in the ament index of this install
        pytest.skip(f'pose_interp is not installed in the ament index: {err}')
    nodes = [e for e in description.entities if isinstance(e, Node)]
    assert len(nodes) == 1


def test_launch_file_names_the_installed_executable_and_parameter_file():
    import ast
    tree = ast.parse(LAUNCH_FILE.read_text())
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
               and isinstance(n.value, str)}
    assert {'pose_interp_node', 'pose_interp', 'pose_interp.yaml', 'config'} <= strings
    setup_text = (REPO / 'setup.py').read_text()
    assert 'pose_interp_node = pose_interp.ros.node:main' in setup_text


@pytest.mark.parametrize('topic', ['ORB-SLAM', '/a//b', '/a/', '1abc', '/a__b', 'a b'])
def test_invalid_topic_names_are_refused_naming_the_parameter(topic):
    with pytest.raises(ConfigError, match=r'gt\.topic = .* is not a valid ROS 2 topic name'):
        cfg.SourceConfig(name='gt', topic=topic, type='PoseStamped').validate()


@pytest.mark.parametrize('topic', ['/pose', 'pose', '~/pose', '/robot1/mocap_pose'])
def test_valid_topic_names_are_accepted(topic):
    assert cfg.SourceConfig(name='gt', topic=topic, type='PoseStamped').validate().topic == topic


def test_bridge_gap_reaches_the_spline_options_and_zero_means_automatic():
    params = cfg.flatten_parameters({'sources': ['gt'], 'gt': {'topic': '/gt',
                                                               'bridge_gap_s': 0.25}})
    source = cfg.config_from_parameters(params).source('gt')
    assert source.spline_options()['bridge_gap_s'] == 0.25
    params['gt.bridge_gap_s'] = 0.0
    assert 'bridge_gap_s' not in cfg.config_from_parameters(params).source('gt').spline_options()


def test_gp_options_from_parameters():
    source = cfg.SourceConfig(name='g', topic='/g', method='gp', gp_noise=(0.002, 0.0035),
                              gp_qc=[1.0, 0.5]).validate()
    assert source.spline_options()['gp_noise'] == (0.002, 0.0035)
    assert source.spline_options()['gp_qc'] == (1.0, 0.5)
    estimated = cfg.SourceConfig(name='g', topic='/g', method='gp').validate()
    assert 'gp_noise' not in estimated.spline_options()
    params = cfg.config_to_parameters(cfg.NodeConfig(sources=(source,)).validate())
    assert params['g.gp_noise'] == [0.002, 0.0035]
    for bad in ([0.1], [-1.0, 2.0], 'x', [float('nan'), 1.0], [True, 1.0]):
        params['g.gp_qc'] = bad
        with pytest.raises(ConfigError, match='g.gp_qc'):
            cfg.config_from_parameters(params)
