"""
What ``make setup`` promises: imports, the services' exact fields, console scripts, package files.

The interface tests need the venv (rclpy and the built interfaces); under another interpreter they
skip with that reason. The package-file tests run anywhere.
"""

from __future__ import annotations

import importlib.metadata as metadata
import importlib.util
import os
from pathlib import Path
import re
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
IFACE_ROOT = REPO_ROOT / 'interfaces' / 'pose_interp_interfaces'

HAVE_RCLPY = importlib.util.find_spec('rclpy') is not None
needs_venv = pytest.mark.skipif(
    not HAVE_RCLPY, reason=f'rclpy not importable in {sys.executable}: run in .venv (make setup)')

# The services as issue 2 defines them; other issues rely on these names, types and this order.
GET_POSE_REQUEST = {
    'source': 'string',
    'stamps': 'sequence<builtin_interfaces/Time>',
    'method': 'string',
    'with_twist': 'boolean',
    'with_covariance': 'boolean',
}
GET_POSE_RESPONSE = {
    'poses': 'sequence<geometry_msgs/PoseStamped>',
    'status': 'sequence<uint8>',
    'twists': 'sequence<geometry_msgs/Twist>',
    'success': 'boolean',
    'message': 'string',
    'covariances': 'sequence<double>',
}
GET_POSE_CONSTANTS = {'OK': 0, 'EXTRAPOLATED': 1, 'OUT_OF_RANGE': 2, 'IN_GAP': 3, 'NO_DATA': 4}
GET_AVERAGE_REQUEST = {
    'sources': 'sequence<string>',
    'start': 'builtin_interfaces/Time',
    'end': 'builtin_interfaces/Time',
    'method': 'string',
}
GET_AVERAGE_RESPONSE = {
    'pose': 'geometry_msgs/PoseWithCovarianceStamped',
    'samples_used': 'uint32',
    'outliers': 'uint32',
    'success': 'boolean',
    'message': 'string',
}
# The packed service as issue 11 defines it.
GET_POSES_REQUEST = {
    'source': 'string',
    'stamps_ns': 'sequence<int64>',
    'method': 'string',
    'with_twist': 'boolean',
    'with_covariance': 'boolean',
}
GET_POSES_RESPONSE = {
    'frame_id': 'string',
    'positions': 'sequence<double>',
    'orientations': 'sequence<double>',
    'status': 'sequence<uint8>',
    'linear': 'sequence<double>',
    'angular': 'sequence<double>',
    'success': 'boolean',
    'message': 'string',
    'covariances': 'sequence<double>',
}
# Every rosdep key that issue 2 names for package.xml.
REQUIRED_DEPENDENCIES = {
    'rclpy', 'geometry_msgs', 'nav_msgs', 'sensor_msgs', 'std_msgs', 'std_srvs', 'diagnostic_msgs',
    'builtin_interfaces', 'tf2_msgs', 'pose_interp_interfaces', 'python3-numpy', 'python3-scipy',
    'python3-rosbags-pip',
}
CONSOLE_SCRIPTS = {
    'pose_interp_node': 'pose_interp.ros.node:main',
    'pose-interp': 'pose_interp.cli.main:main',
}
DEPENDENCY_TAGS = ('depend', 'exec_depend', 'build_depend', 'build_export_depend', 'test_depend',
                   'buildtool_depend')


def _dependencies(package_xml: Path) -> set[str]:
    root = ET.parse(package_xml).getroot()
    return {element.text.strip() for tag in DEPENDENCY_TAGS for element in root.iter(tag)}


@needs_venv
def test_ros_imports_work_with_no_environment_variables():
    # The wheels' bootstrapper re-executes the interpreter with LD_LIBRARY_PATH set and marks the
    # environment; a fresh user shell has neither, nor any ROS variable.
    env = {key: value for key, value in os.environ.items()
           if key not in ('PYTHONPATH', 'AMENT_PREFIX_PATH', 'LD_LIBRARY_PATH',
                          'CMAKE_PREFIX_PATH', '_ROS_WHEELS_BOOTSTRAP_COMPLETE')}
    code = ('import rclpy, pose_interp_interfaces.srv, tf2_msgs.msg, std_srvs.srv, nav_msgs.msg, '
            'sensor_msgs.msg, diagnostic_msgs.msg, geometry_msgs.msg; print(rclpy.__file__)')
    result = subprocess.run([sys.executable, '-c', code], env=env, cwd='/', capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert Path(result.stdout.strip()).is_relative_to(sys.prefix)


@needs_venv
def test_get_pose_fields_types_and_constants():
    from pose_interp_interfaces.srv import GetPose

    assert GetPose.Request.get_fields_and_field_types() == GET_POSE_REQUEST
    assert list(GetPose.Request.get_fields_and_field_types()) == list(GET_POSE_REQUEST)
    assert list(GetPose.Response.get_fields_and_field_types()) == list(GET_POSE_RESPONSE)
    assert GetPose.Response.get_fields_and_field_types() == GET_POSE_RESPONSE
    for name, value in GET_POSE_CONSTANTS.items():
        assert getattr(GetPose.Response, name) == value, name
    assert GetPose.Response.IN_GAP == 3


@needs_venv
def test_get_pose_constants_match_core_status_codes():
    from pose_interp_interfaces.srv import GetPose

    from pose_interp.core import status

    for name in GET_POSE_CONSTANTS:
        assert getattr(GetPose.Response, name) == getattr(status, name), name


@needs_venv
def test_get_average_fields_and_types():
    from pose_interp_interfaces.srv import GetAverage

    assert list(GetAverage.Request.get_fields_and_field_types().items()) == list(
        GET_AVERAGE_REQUEST.items())
    assert list(GetAverage.Response.get_fields_and_field_types().items()) == list(
        GET_AVERAGE_RESPONSE.items())


@needs_venv
def test_get_poses_fields_and_types():
    from pose_interp_interfaces.srv import GetPoses

    assert list(GetPoses.Request.get_fields_and_field_types().items()) == list(
        GET_POSES_REQUEST.items())
    assert list(GetPoses.Response.get_fields_and_field_types().items()) == list(
        GET_POSES_RESPONSE.items())


@needs_venv
def test_tf2_message_type_name_and_fields():
    from tf2_msgs.msg import TFMessage

    assert TFMessage.get_fields_and_field_types() == {
        'transforms': 'sequence<geometry_msgs/TransformStamped>'}
    assert TFMessage.__module__.startswith('tf2_msgs.msg')


@needs_venv
def test_services_round_trip_through_the_built_typesupport():
    # Serialising goes through the C typesupport libraries that setup built and installed.
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PoseStamped
    from pose_interp_interfaces.srv import GetAverage, GetPose
    from rclpy.serialization import deserialize_message, serialize_message

    request = GetPose.Request(source='vicon', stamps=[Time(sec=5, nanosec=7), Time(sec=1)],
                              method='', with_twist=True)
    again = deserialize_message(serialize_message(request), GetPose.Request)
    assert again.source == 'vicon'
    assert [(t.sec, t.nanosec) for t in again.stamps] == [(5, 7), (1, 0)]
    assert again.with_twist is True

    pose = PoseStamped()
    pose.pose.orientation.w = 1.0
    response = GetPose.Response(poses=[pose], status=[GetPose.Response.IN_GAP], success=False,
                                message='in a gap')
    again = deserialize_message(serialize_message(response), GetPose.Response)
    assert list(again.status) == [3]
    assert again.poses[0].pose.orientation.w == 1.0
    assert again.message == 'in a gap'

    average = GetAverage.Response(samples_used=12, outliers=2, success=True)
    again = deserialize_message(serialize_message(average), GetAverage.Response)
    assert (again.samples_used, again.outliers) == (12, 2)
    assert len(again.pose.pose.covariance) == 36


@needs_venv
def test_installed_service_definitions_are_the_sources():
    # A stale venv (sources edited, setup not rerun) shows up here.
    share = Path(sys.prefix) / 'share' / 'pose_interp_interfaces' / 'srv'
    for name in ('GetPose.srv', 'GetAverage.srv', 'GetPoses.srv'):
        assert (share / name).read_text() == (IFACE_ROOT / 'srv' / name).read_text(), name


@needs_venv
def test_console_scripts_are_installed_with_their_entry_points():
    bin_dir = Path(sys.prefix) / 'bin'
    installed = {ep.name: ep.value for ep in metadata.entry_points(group='console_scripts')}
    for name, target in CONSOLE_SCRIPTS.items():
        script = bin_dir / name
        assert script.is_file() and os.access(script, os.X_OK), script
        assert installed.get(name) == target, (name, installed.get(name))


@needs_venv
def test_ament_index_finds_the_package_share_in_the_venv():
    env = dict(os.environ, AMENT_PREFIX_PATH=sys.prefix)
    code = ('from ament_index_python.packages import get_package_share_directory as share; '
            "print(share('pose_interp')); print(share('pose_interp_interfaces'))")
    result = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    share, iface_share = (Path(line) for line in result.stdout.split())
    assert (share / 'package.xml').resolve() == REPO_ROOT / 'package.xml'
    assert (iface_share / 'srv' / 'GetPose.srv').is_file()
    if (REPO_ROOT / 'config' / 'pose_interp.yaml').is_file():
        assert (share / 'config' / 'pose_interp.yaml').is_file()


def test_package_xml_is_format_3_ament_python_and_names_every_dependency():
    package_xml = REPO_ROOT / 'package.xml'
    root = ET.parse(package_xml).getroot()
    assert root.get('format') == '3'
    assert root.findtext('name') == 'pose_interp'
    assert root.findtext('export/build_type') == 'ament_python'
    missing = REQUIRED_DEPENDENCIES - _dependencies(package_xml)
    assert not missing, f'package.xml lacks {sorted(missing)}'


def test_package_xml_is_valid_for_catkin_pkg():
    catkin_package = pytest.importorskip('catkin_pkg.package', reason='catkin_pkg not installed')
    for path in (REPO_ROOT / 'package.xml', IFACE_ROOT / 'package.xml',
                 REPO_ROOT / 'interfaces' / 'tf2_msgs' / 'package.xml'):
        package = catkin_package.parse_package(path)
        assert package.package_format == 3, path
        package.validate()


def test_interface_packages_are_rosidl_packages():
    for folder, name in ((IFACE_ROOT, 'pose_interp_interfaces'),
                         (REPO_ROOT / 'interfaces' / 'tf2_msgs', 'tf2_msgs')):
        root = ET.parse(folder / 'package.xml').getroot()
        assert root.findtext('name') == name
        assert root.findtext('export/build_type') == 'ament_cmake'
        assert root.findtext('member_of_group') == 'rosidl_interface_packages'
        assert f'project({name})' in (folder / 'CMakeLists.txt').read_text()
    # In a Jazzy workspace the real tf2_msgs must win: colcon skips the fallback.
    assert (REPO_ROOT / 'interfaces' / 'tf2_msgs' / 'COLCON_IGNORE').is_file()


def test_setup_products_and_ament_files_exist():
    assert (REPO_ROOT / 'resource' / 'pose_interp').is_file()
    setup_cfg = (REPO_ROOT / 'setup.cfg').read_text()
    assert 'script_dir=$base/lib/pose_interp' in setup_cfg
    assert 'install_scripts=$base/lib/pose_interp' in setup_cfg
    setup_py = (REPO_ROOT / 'setup.py').read_text()
    for name, target in CONSOLE_SCRIPTS.items():
        assert f"'{name} = {target}'" in setup_py, name
    for pinned in ('constraints.txt', 'constraints-compat.txt'):
        lines = [line for line in (REPO_ROOT / pinned).read_text().splitlines()
                 if line and not line.startswith('#')]
        assert lines and all('==' in line for line in lines), pinned
    compat = (REPO_ROOT / 'constraints-compat.txt').read_text().splitlines()
    assert 'numpy==1.26.4' in compat and 'scipy==1.11.4' in compat


def test_no_bare_ros_package_is_requested():
    # A bare ros-<pkg> without an == pin resolves to Kilted and breaks rclpy 7.1.6.
    for line in (REPO_ROOT / 'tools' / 'requirements.in').read_text().splitlines():
        requirement = line.split('#')[0].strip()
        if requirement.startswith('ros-'):
            assert requirement.startswith('ros-jazzy-') or '==' in requirement, requirement


def test_constraints_pin_jazzy_rclpy():
    pins = dict(line.split('==', 1) for line in
                (REPO_ROOT / 'constraints.txt').read_text().splitlines()
                if '==' in line and not line.startswith('#'))
    assert pins.get('ros-jazzy-rclpy') == '7.1.6'
    assert pins.get('ros-rclpy') == '7.1.6'


def test_setup_python_lookup_rejects_a_missing_interpreter():
    env = dict(os.environ, PYTHON='/nonexistent/python3')
    result = subprocess.run(['bash', str(REPO_ROOT / 'tools' / 'setup.sh'), 'python'], env=env,
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [
        'error: setup: PYTHON=/nonexistent/python3 does not run, or is older than 3.10']


@needs_venv
def test_interface_build_failure_is_one_line_and_a_log_tail(tmp_path):
    source = tmp_path / 'broken_interfaces'
    (source / 'srv').mkdir(parents=True)
    # An invalid field name fails rosidl's adapter at configure time, before anything compiles.
    (source / 'srv' / 'Broken.srv').write_text('int32 Bad-Name\n---\nbool ok\n')
    (source / 'CMakeLists.txt').write_text(
        (IFACE_ROOT / 'CMakeLists.txt').read_text()
        .replace('pose_interp_interfaces', 'broken_interfaces')
        .replace('srv/GetPose.srv\n  srv/GetAverage.srv\n  srv/GetPoses.srv', 'srv/Broken.srv'))
    (source / 'package.xml').write_text(
        (IFACE_ROOT / 'package.xml').read_text().replace('pose_interp_interfaces',
                                                         'broken_interfaces'))
    build = tmp_path / 'build'
    result = subprocess.run(
        ['bash', str(REPO_ROOT / 'tools' / 'build_interfaces.sh'), sys.prefix, str(source),
         str(build)],
        env=dict(os.environ, POSE_INTERP_LOG_TAIL='10'), capture_output=True, text=True,
        timeout=120)
    assert result.returncode != 0
    lines = result.stderr.splitlines()
    assert lines[0].startswith('error: broken_interfaces: cmake configure failed; full log: ')
    assert lines[1].startswith('  first error: CMake Error')
    assert len(lines) <= 12
    assert "'Bad-Name' is an invalid field name" in (build / 'build.log').read_text()
    assert (build / 'build.log').stat().st_size > 0
    assert not (Path(sys.prefix) / 'share' / 'broken_interfaces').exists()


def test_pytest_wrapper_treats_no_tests_as_success_and_passes_failures(tmp_path):
    (tmp_path / 'empty').mkdir()
    result = subprocess.run(
        ['bash', str(REPO_ROOT / 'tools' / 'pytest.sh'), sys.executable, '-p', 'no:cacheprovider',
         str(tmp_path / 'empty')], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'no tests were collected (exit 5)' in result.stdout

    failing = tmp_path / 'test_fails.py'
    failing.write_text('def test_fails():\n    assert 1 == 2\n')
    result = subprocess.run(
        ['bash', str(REPO_ROOT / 'tools' / 'pytest.sh'), sys.executable, '-q', '-p',
         'no:cacheprovider', str(failing)], capture_output=True, text=True, timeout=120,
        cwd=tmp_path)
    assert result.returncode == 1
    assert '1 failed' in result.stdout
    assert 'error: pytest failed (exit 1)' in result.stderr


def test_ros_env_claims_a_domain_keeps_discovery_local_and_passes_the_exit_code():
    code = ('import os, sys; print(os.environ["ROS_DOMAIN_ID"], '
            'os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]); sys.exit(7)')
    env = {key: value for key, value in os.environ.items()
           if key not in ('POSE_INTERP_KEEP_DOMAIN', 'ROS_AUTOMATIC_DISCOVERY_RANGE')}
    result = subprocess.run(
        [sys.executable, str(REPO_ROOT / 'tools' / 'ros_env.py'), sys.executable, '-c', code],
        env=env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 7, result.stderr
    domain_id, discovery = result.stdout.split()
    assert 101 <= int(domain_id) <= 232
    # This session holds its own claim, so the command got another id.
    assert domain_id != os.environ.get('ROS_DOMAIN_ID')
    assert discovery == 'LOCALHOST'


def _stale_steps(tree: Path) -> list[str]:
    """The setup steps that ``make`` would run in ``tree`` (dry run, nothing executed)."""
    result = subprocess.run(['make', '-n', '--no-print-directory', '_setup'], cwd=tree,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    return re.findall(r'tools/setup\.sh (\w+)', result.stdout)


def test_setup_reruns_only_the_steps_whose_inputs_changed(tmp_path):
    tree = tmp_path / 'clone'
    inputs = ['Makefile', 'constraints.txt', 'tools/requirements.in', 'tools/setup.sh',
              'tools/build_interfaces.sh', 'tools/cmake/strip_foreign_includes.cmake', 'setup.py',
              'setup.cfg', 'package.xml', 'resource/pose_interp',
              'interfaces/pose_interp_interfaces/CMakeLists.txt',
              'interfaces/pose_interp_interfaces/package.xml',
              'interfaces/pose_interp_interfaces/srv/GetPose.srv',
              'interfaces/pose_interp_interfaces/srv/GetPoses.srv']
    for name in inputs:
        (tree / name).parent.mkdir(parents=True, exist_ok=True)
        (tree / name).write_bytes((REPO_ROOT / name).read_bytes())
        os.utime(tree / name, (1_000_000, 1_000_000))
    assert _stale_steps(tree) == ['venv', 'deps', 'interfaces', 'project', 'check']

    stamps = ['.stamp-venv', '.stamp-deps', '.stamp-interfaces', '.stamp-project', '.setup-ok']
    (tree / '.venv').mkdir()
    for index, stamp in enumerate(stamps):
        (tree / '.venv' / stamp).touch()
        os.utime(tree / '.venv' / stamp, (2_000_000 + index, 2_000_000 + index))
    assert _stale_steps(tree) == []

    os.utime(tree / 'interfaces/pose_interp_interfaces/srv/GetPoses.srv', (3_000_000, 3_000_000))
    assert _stale_steps(tree) == ['interfaces', 'check']
    os.utime(tree / 'interfaces/pose_interp_interfaces/srv/GetPose.srv', (3_000_000, 3_000_000))
    assert _stale_steps(tree) == ['interfaces', 'check']
    os.utime(tree / 'setup.py', (3_000_000, 3_000_000))
    assert _stale_steps(tree) == ['interfaces', 'project', 'check']
    os.utime(tree / 'constraints.txt', (3_000_000, 3_000_000))
    assert _stale_steps(tree) == ['deps', 'interfaces', 'project', 'check']
