"""
The edges a new user hits, each fixed.

--at units, --allow-partial, play's help and --remap, plot file modes, the demo's temp folder,
info's rounding, evaluate's figure, progress bars.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import re
import stat
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from pose_interp.cli.evaluate import break_at_wraps, curve_styles
from pose_interp.io.at_units import read_at_file
from pose_interp.io.errors import InputFileError
from pose_interp.io.trajectory_files import read_trajectory, read_tum

from helpers import cli_exe, run_on_a_terminal, write_stamps_file

FR1 = 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-groundtruth.txt'
EUROC = 'euroc_v102/V102_groundtruth.csv'
EVO_BAG = 'evo_ros_example_bag/ROS_example.bag'
RUN_TIMEOUT_S = 120


def cli(*args, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([str(cli_exe()), *map(str, args)], capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S, **kwargs)


def _integer_file(path: Path, values) -> Path:
    path.write_text(''.join(f'{int(v)}\n' for v in values))
    return path


@pytest.mark.parametrize('unit, per_s', [('s', 1), ('ms', 1000), ('us', 10**6)])
def test_at_unit_auto_refuses_integers_in_another_unit(shared_data, tmp_path, unit, per_s):
    src = read_trajectory(shared_data / FR1)
    t = src.t_ns[10:-10:40]
    values = t // (10**9 // per_s)
    at = _integer_file(tmp_path / 'at.txt', values)
    with pytest.raises(InputFileError, match=f'fit it as {unit}: pass --at-unit {unit}'):
        read_at_file(at, 'auto', src.t_ns)
    proc = cli('interpolate', shared_data / FR1, '--at', at, '-o', tmp_path / 'auto.txt')
    assert proc.returncode == 2 and f'--at-unit {unit}' in proc.stderr
    assert not (tmp_path / 'auto.txt').exists()
    # Whole seconds round some stamps out of the recording: partial is expected there.
    ok = cli('interpolate', shared_data / FR1, '--at', at, '--at-unit', unit, '-o',
             tmp_path / 'unit.txt', '--allow-partial')
    assert ok.returncode == 0, ok.stderr
    asked = values * (10**9 // per_s)
    inside = asked[(asked >= src.t_ns[0]) & (asked <= src.t_ns[-1])]
    served = read_tum(tmp_path / 'unit.txt', order='keep').t_ns
    assert served.size > 0.9 * asked.size  # not read as nanoseconds: almost all served
    assert np.all(np.isin(served, inside))  # at exactly the stamps asked, in that unit


def test_at_unit_auto_keeps_real_nanoseconds_and_decimal_seconds(shared_data, tmp_path):
    src = read_trajectory(shared_data / FR1)
    t = src.t_ns[10:-10:40] + 123
    np.testing.assert_array_equal(read_at_file(_integer_file(tmp_path / 'ns.txt', t), 'auto',
                                               src.t_ns), t)
    np.testing.assert_array_equal(read_at_file(write_stamps_file(tmp_path / 's.txt', t),
                                               'auto', src.t_ns), t)
    # Explicit milliseconds with decimals are exact too.
    (tmp_path / 'ms.txt').write_text('1305031102160.407001\n')
    assert read_at_file(tmp_path / 'ms.txt', 'ms').tolist() == [1305031102160407001]
    (tmp_path / 'bad.txt').write_text('12\nnan\n')
    with pytest.raises(InputFileError, match=r'bad.txt:2: not a number of ms'):
        read_at_file(tmp_path / 'bad.txt', 'ms')


def test_allow_partial(shared_data, tmp_path):
    src = read_trajectory(shared_data / FR1)
    some = write_stamps_file(tmp_path / 'some.txt', [src.t_ns[5], src.t_ns[-1] + 10**10])
    none = write_stamps_file(tmp_path / 'none.txt', [src.t_ns[-1] + 10**10])
    assert cli('interpolate', shared_data / FR1, '--at', some, '-o', tmp_path / 'a.txt'
               ).returncode == 1
    allowed = cli('interpolate', shared_data / FR1, '--at', some, '--allow-partial', '-o',
                  tmp_path / 'b.txt', '--status-out', tmp_path / 'b.status')
    assert allowed.returncode == 0, allowed.stderr
    assert '1 of 2 stamps served' in allowed.stderr
    assert 'OUT_OF_RANGE' in (tmp_path / 'b.status').read_text()
    assert cli('interpolate', shared_data / FR1, '--at', none, '--allow-partial', '-o',
               tmp_path / 'c.txt').returncode == 1  # nothing served is never a success


def test_play_help_example_runs_and_remap_stays_out_of_rcl(shared_data):
    pytest.importorskip('rclpy', reason='play needs rclpy')
    help_text = cli('play', '--help').stdout
    assert '--topics groundtruth ORB-SLAM --remap ORB-SLAM:=orb_slam' in help_text
    proc = subprocess.run(
        ['timeout', '-k', '5', '90', str(cli_exe()), 'play', str(shared_data / EVO_BAG),
         '--topics', 'groundtruth', 'ORB-SLAM', '--remap', 'ORB-SLAM:=orb_slam', '--rate',
         '2000', '--start-delay', '0', '--linger', '0'],
        capture_output=True, text=True, timeout=100)
    assert proc.returncode == 0, proc.stderr
    assert 'on 2 topics in 1 pass(es)' in proc.stderr
    assert 'deprecated' not in proc.stderr.lower() and 'Traceback' not in proc.stderr


def test_plot_mode_follows_umask_like_other_outputs(shared_data, tmp_path):
    plot, out = tmp_path / 'errors.png', tmp_path / 'out.txt'
    ev = cli('evaluate', shared_data / FR1, '--plot', plot, preexec_fn=lambda: os.umask(0o022))
    assert ev.returncode == 0, ev.stderr
    it = cli('interpolate', shared_data / FR1, '--rate', '5', '--allow-partial', '-o', out,
             preexec_fn=lambda: os.umask(0o022))
    assert it.returncode == 0, it.stderr
    assert stat.S_IMODE(plot.stat().st_mode) == stat.S_IMODE(out.stat().st_mode) == 0o644


def test_demo_leaves_no_temp_folder(tmp_path):
    pytest.importorskip('rclpy', reason='the demo needs rclpy')
    tmp = tmp_path / 'tmp'
    tmp.mkdir()
    proc = subprocess.run([sys.executable, '-m', 'pose_interp.demo'], capture_output=True,
                          text=True, timeout=RUN_TIMEOUT_S, env=dict(os.environ, TMPDIR=str(tmp)))
    assert proc.returncode == 0, proc.stderr
    assert list(tmp.iterdir()) == []


def test_info_rates_are_rounded(shared_data):
    proc = cli('info', shared_data / FR1)
    assert proc.returncode == 0, proc.stderr
    rate = next(line for line in proc.stdout.splitlines() if line.startswith('rate_hz:'))
    assert re.fullmatch(r'rate_hz:\s+[0-9]+\.[0-9]{3}', rate), rate
    assert not re.search(r'\.[0-9]{7,}', proc.stdout), proc.stdout


def _result(method, trans, rot):
    return SimpleNamespace(method=method, t_ns=np.arange(len(trans)),
                           translation_error_m=np.asarray(trans, dtype=float),
                           rotation_error_rad=np.asarray(rot, dtype=float))


def test_equal_curves_stay_visible_and_rotvec_breaks_at_wrap():
    a = _result('linear', [1.0, 2.0], [0.1, 0.2])
    b = _result('scipy', [1.0, 2.0], [0.1, 0.2])
    c = _result('spline', [1.0, 2.5], [0.1, 0.2])
    styles = curve_styles([a, b, c])
    assert styles[0] == ('linear', {}) and styles[2] == ('spline', {})
    assert styles[1][0] == 'scipy (= linear)' and styles[1][1].get('ls') == '--'
    # An angle passing pi about z: the logarithm jumps from +pi-e to -pi+e.
    ts = np.array([0.0, 1.0, 2.0, 3.0])
    rotvec = np.array([[0, 0, 3.0], [0, 0, 3.1], [0, 0, -3.1], [0, 0, -3.0]])
    ts2, rv2 = break_at_wraps(ts, rotvec)
    assert ts2.shape == (5,) and np.isnan(ts2[2]) and np.all(np.isnan(rv2[2]))
    same_t, same_rv = break_at_wraps(ts[:2], rotvec[:2])
    assert same_t.shape == (2,) and not np.any(np.isnan(same_rv))


def test_progress_on_terminal_forced_and_quiet(shared_data, tmp_path):
    args = [str(cli_exe()), 'interpolate', str(shared_data / EUROC), '--rate', '3000']
    code, seen = run_on_a_terminal([*args, '-o', str(tmp_path / 'tty.txt')], RUN_TIMEOUT_S)
    assert code == 0
    assert b'interpolate: 100%' in seen and b'stamp/s' in seen
    code, seen = run_on_a_terminal([*args, '-o', str(tmp_path / 'quiet.txt'), '--quiet'],
                                   RUN_TIMEOUT_S)
    assert code == 0 and b'100%' not in seen
    forced = cli(*args[1:], '-o', tmp_path / 'forced.txt', '--progress')
    assert forced.returncode == 0 and 'interpolate: 100%' in forced.stderr
    # A multi-input run draws one bar over the inputs.
    many = cli('interpolate', shared_data / FR1, shared_data / EUROC, '--rate', '5', '-o',
               tmp_path / 'many', '--progress', '--allow-partial')
    assert many.returncode == 0, many.stderr
    assert 'interpolate: 100%' in many.stderr and '2/2' in many.stderr


# ------------------------------------------------------------------ int64 stamps offline

def _one_line_error(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert 'Traceback' not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    return lines[0]


def test_interpolate_far_stamp_is_not_extrapolated(shared_data, tmp_path):
    src = read_trajectory(shared_data / FR1)
    stamps = write_stamps_file(tmp_path / 'far.txt', [-8 * 10**18, src.t_ns[-1] + 50_000_000])
    out = tmp_path / 'far_out.txt'
    # it was "2 of 2 stamps served", exit 0, with a pose 4.37e9 m away
    proc = cli('interpolate', shared_data / FR1, '--at', stamps, '--extrapolation', 'linear',
               '--max-extrapolation', '1.0', '-o', out)
    assert proc.returncode == 1, proc.stderr
    assert '1 of 2 stamps served' in proc.stderr and 'OUT_OF_RANGE' in proc.stderr
    assert read_tum(out).t_ns.tolist() == [int(src.t_ns[-1]) + 50_000_000]


@pytest.mark.parametrize('offset_s', ['8e9', '1e10', '-1e19'])
def test_time_offset_that_wraps_is_refused(shared_data, tmp_path, offset_s):
    out = tmp_path / 'shifted.txt'
    proc = cli('interpolate', shared_data / FR1, '--rate', '10', f'--time-offset={offset_s}',
               '-o', out)
    line = _one_line_error(proc)
    assert 'int64 nanosecond range' in line, line
    assert not out.exists()


# ------------------------------------------------------------------ play: no module a bag names

def test_play_never_imports_a_module_a_bag_names(tmp_path):
    pytest.importorskip('rclpy', reason='play needs rclpy')
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    from rosbags.typesys.msg import get_types_from_msg

    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg('int32 data', 'this/msg/Foo'))
    bag = tmp_path / 'this_bag'
    with Writer(bag, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        con = writer.add_connection('/foo', 'this/msg/Foo', typestore=store)
        writer.write(con, 1, store.serialize_cdr(store.types['this/msg/Foo'](data=1),
                                                 'this/msg/Foo'))
    proc = subprocess.run(
        ['timeout', '-k', '5', '60', str(cli_exe()), 'play', str(bag), '--topics', '/foo',
         '--start-delay', '0', '--linger', '0'],
        capture_output=True, text=True, timeout=70)
    line = _one_line_error(proc)
    assert "'this/msg/Foo' is not a ROS 2 Jazzy message type" in line, line
    # importing the module 'this' prints the Zen of Python
    assert 'Zen of Python' not in proc.stdout + proc.stderr


# ------------------------------------------------------------------ info: header stamps

NAV2 = 'nav2_turtlebot_sim_mcap/nav2_turtlebot.mcap'


def test_info_shows_header_stamps_and_receive_times(shared_data):
    proc = cli('info', shared_data / NAV2)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    odom = next(i for i, line in enumerate(lines) if line.startswith('/odom '))
    header, receive = lines[odom].split(), lines[odom + 1].split()
    # the poses are stamped 928.8 .. 1025.5 s; the bag received them at epoch times
    assert header[3:6] == ['header', '928.800', '1025.496'], lines[odom]
    assert header[-1] == '1.764' and receive[0] == 'receive' and receive[-1] == '2.157'
    assert lines[1].startswith('stamps:') and '928.800' not in lines[1]  # /amcl_pose: 924.1
    record = json.loads(cli('info', shared_data / NAV2, '--json').stdout)
    odom_record = next(t for t in record['topics'] if t['topic'] == '/odom')
    assert odom_record['header']['first_ns'] == 928_800_000_000
    assert odom_record['first_ns'] > 10**18  # receive time, kept under its old name


def test_info_on_an_empty_bag(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    bag = tmp_path / 'empty_bag'
    with Writer(bag, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        writer.add_connection('/odom', 'nav_msgs/msg/Odometry', typestore=store)
    proc = cli('info', bag)
    assert proc.returncode == 0, proc.stderr
    assert 'duration: 0 s (no messages)' in proc.stdout and '-9223372036' not in proc.stdout
    record = json.loads(cli('info', bag, '--json').stdout)
    assert record['duration_s'] is None and record['start_ns'] is None


def test_info_reads_ros1_header_stamps_as_the_readers_do(shared_data):
    from pose_interp.io import bags

    record = json.loads(cli('info', shared_data / EVO_BAG, '--json').stdout)
    topic = next(t for t in record['topics'] if t['topic'] == 'groundtruth')
    stamps = np.sort(bags.read_bag_stamps(shared_data / EVO_BAG, 'groundtruth'))
    assert (topic['header']['first_ns'], topic['header']['last_ns']) == (int(stamps[0]),
                                                                          int(stamps[-1]))
