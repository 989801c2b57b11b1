"""The ``pose-interp`` console script, run as a user runs it: exit codes, outputs, messages."""

from __future__ import annotations

import json
import os
from pathlib import Path
import subprocess

import numpy as np
import pytest

from pose_interp.core.averaging import average_poses
from pose_interp.core.spline import PoseSpline
from pose_interp.core.status import EXTRAPOLATED, OK
from pose_interp.io.stamps import seconds_text_from_ns
from pose_interp.io.trajectory_files import read_trajectory, read_tum

from helpers import cli_exe, run_on_a_terminal, write_stamps_file

FR1 = 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-groundtruth.txt'
EUROC = 'euroc_v102/V102_groundtruth.csv'
NAV2 = 'nav2_turtlebot_sim_mcap/nav2_turtlebot.mcap'
EVO_BAG = 'evo_ros_example_bag/ROS_example.bag'
TF_BAG = 'evo_tf_bag/tf_example.bag'
# Every command here reads at most a few MB: anything slower is stuck.
RUN_TIMEOUT_S = 120


def cli(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([str(cli_exe()), *map(str, args)], capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S, cwd=cwd)


def _one_error_line(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, proc.stderr
    assert 'Traceback' not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if 'error' in line]
    assert len(lines) == 1, proc.stderr
    return lines[0]


def _stamps_file(tmp_path: Path, t_ns, name='at.txt') -> Path:
    return write_stamps_file(tmp_path / name, t_ns)


def test_help_lists_commands():
    proc = cli('--help')
    assert proc.returncode == 0
    for command in ('interpolate', 'average', 'evaluate', 'play', 'info'):
        assert command in proc.stdout
    for command in ('interpolate', 'average', 'evaluate', 'play', 'info'):
        sub = cli(command, '--help')
        assert sub.returncode == 0 and 'examples:' in sub.stdout


def test_interpolate_matches_core(shared_data, tmp_path):
    src = read_trajectory(shared_data / FR1)
    t = src.t_ns[5:-5:7] + 1_234_567  # between samples, inside the span
    out = tmp_path / 'out.txt'
    proc = cli('interpolate', shared_data / FR1, '--at', _stamps_file(tmp_path, t), '-o', out)
    spline = PoseSpline(src.t_ns, src.p_xyz, src.q_xyzw)
    p, q, status = spline.evaluate_with_status(t)
    served = (status == OK) | (status == EXTRAPOLATED)
    assert proc.returncode == (0 if served.all() else 1), proc.stderr
    got = read_tum(out)
    np.testing.assert_array_equal(got.t_ns, t[served])
    np.testing.assert_array_equal(got.p_xyz, p[served])
    np.testing.assert_array_equal(got.q_xyzw, q[served])
    assert f'{served.sum()} of {t.size} stamps served' in proc.stderr


def test_interpolate_partial_exit_1(shared_data, tmp_path):
    src = read_trajectory(shared_data / FR1)
    t = [src.t_ns[0] - 10**9, src.t_ns[10] + 5, src.t_ns[-1] + 10**9]
    out = tmp_path / 'out.txt'
    proc = cli('interpolate', shared_data / FR1, '--at', _stamps_file(tmp_path, t), '-o', out)
    assert proc.returncode == 1
    assert '2 OUT_OF_RANGE' in proc.stderr and '1 OK' in proc.stderr
    assert read_tum(out).t_ns.tolist() == [t[1]]
    # With hold extrapolation far enough, all three are served.
    out2 = tmp_path / 'out2.txt'
    proc = cli('interpolate', shared_data / FR1, '--at', tmp_path / 'at.txt', '-o', out2,
               '--extrapolation', 'hold', '--max-extrapolation', '2.0')
    assert proc.returncode == 0, proc.stderr
    assert len(read_tum(out2)) == 3


def test_at_tokens_seconds_and_ns_exact(shared_data, tmp_path):
    at = tmp_path / 'at.txt'
    at.write_text('# camera stamps\n1305031100.123456789\n1305031100123456790\n\n'
                  '1.3050311001234568e9\n')
    out = tmp_path / 'o.txt'
    proc = cli('interpolate', shared_data / FR1, '--at', at, '-o', out)
    assert proc.returncode == 0, proc.stderr
    stamps = [line.split()[0] for line in out.read_text().splitlines()[1:]]
    assert stamps == ['1305031100.123456789', '1305031100.123456790', '1305031100.123456800']


def test_existing_output_needs_force(shared_data, tmp_path):
    out = tmp_path / 'o.txt'
    out.write_text('keep me\n')
    args = ['interpolate', shared_data / FR1, '--rate', '10', '-o', out, '--max-gap', '1.0']
    line = _one_error_line(cli(*args))
    assert 'exists' in line and '--force' in line
    assert out.read_text() == 'keep me\n'
    assert cli(*args, '--force').returncode == 0
    assert len(read_tum(out)) > 290


def test_bad_row_exit_2_nothing_written(shared_data, tmp_path):
    lines = (shared_data / FR1).read_text().splitlines()
    fields = lines[10].split()
    fields[2] = 'nan'
    lines[10] = ' '.join(fields)
    bad = tmp_path / 'bad.txt'
    bad.write_text('\n'.join(lines) + '\n')
    out = tmp_path / 'o.txt'
    line = _one_error_line(cli('interpolate', bad, '--rate', '5', '-o', out))
    assert f'{bad}:11:' in line and 'not finite' in line
    assert not out.exists()
    proc = cli('interpolate', bad, '--rate', '5', '-o', out, '--skip-invalid', '--max-gap', '1.0')
    assert proc.returncode == 0, proc.stderr
    assert 'skipped 1 invalid rows' in proc.stderr
    assert out.exists()


def test_wrong_column_count(tmp_path):
    bad = tmp_path / 'cols.txt'
    bad.write_text('1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n3.0 0 0 0 0 0 0 1\n')
    line = _one_error_line(cli('interpolate', bad, '--rate', '5', '-o', tmp_path / 'o.txt'))
    assert f'{bad}:2:' in line and '7 columns' in line
    assert not (tmp_path / 'o.txt').exists()


def test_unknown_topic_lists_topics(shared_data, tmp_path):
    out = tmp_path / 'o.txt'
    line = _one_error_line(cli('interpolate', shared_data / NAV2, '--topic', '/pose', '--rate',
                               '1', '-o', out))
    assert "no topic '/pose'" in line
    for topic in ('/odom', '/amcl_pose', '/tf', '/tf_static'):
        assert topic in line
    assert not out.exists()


@pytest.mark.parametrize('args,what', [
    (['--stamps-topic', '/x'], 'needs a bag'),
    (['--at', 'MISSING'], 'cannot read'),
    (['--rate', '0'], 'positive'),
    (['--rate', '5', '--max-gap', '-1'], 'max_gap_s'),
    (['--rate', '5', '--topic', '/odom'], 'for bags'),
])
def test_bad_usage_exit_2(shared_data, tmp_path, args, what):
    out = tmp_path / 'o.txt'
    args = [tmp_path / a if a == 'MISSING' else a for a in args]
    line = _one_error_line(cli('interpolate', shared_data / FR1, '-o', out, *args))
    assert what in line
    assert os.listdir(tmp_path) == []


def test_argparse_usage_errors(shared_data, tmp_path):
    assert cli('interpolate', shared_data / FR1, '--rate', '5').returncode == 2
    assert cli('interpolate', shared_data / FR1, '-o', tmp_path / 'o', '--rate', '5',
               '--at', 'x').returncode == 2
    assert cli('frobnicate').returncode == 2
    assert os.listdir(tmp_path) == []


def test_stamps_topic_to_bag(shared_data, tmp_path):
    from pose_interp.io import bags

    out = tmp_path / 'amcl_stamps.mcap'
    proc = cli('interpolate', shared_data / NAV2, '--topic', '/odom', '--stamps-topic',
               '/amcl_pose', '-o', out)
    assert proc.returncode == 1  # the first AMCL pose predates odometry
    amcl = bags.read_bag_stamps(shared_data / NAV2, '/amcl_pose')
    odom = bags.read_bag_poses(shared_data / NAV2, '/odom')
    inside = amcl[(amcl >= odom.t_ns[0]) & (amcl <= odom.t_ns[-1])]
    got = bags.read_bag_poses(out)
    assert got.frame_id == 'odom' and got.topic == '/pose_interp/pose'
    np.testing.assert_array_equal(got.t_ns, np.unique(inside))


def test_tf_to_bag_directory_and_back(shared_data, tmp_path):
    out = tmp_path / 'tf_50hz'
    proc = cli('interpolate', shared_data / TF_BAG, '--parent', 'odom', '--child',
               'base_footprint', '--rate', '50', '-o', out, '--output-format', 'bag',
               '--method', 'linear')
    assert proc.returncode == 0, proc.stderr
    assert (out / 'metadata.yaml').is_file()
    proc = cli('interpolate', out, '--rate', '10', '-o', tmp_path / 'back.txt')
    assert proc.returncode == 0, proc.stderr
    t = read_tum(tmp_path / 'back.txt').t_ns
    assert np.all(np.diff(t) == 100_000_000)


def test_static_transform_served_everywhere(shared_data, tmp_path):
    at = _stamps_file(tmp_path, [0, 1714741164177519307])
    out = tmp_path / 'o.txt'
    proc = cli('interpolate', shared_data / TF_BAG, '--parent', 'base_footprint', '--child',
               'base_link', '--at', at, '-o', out)
    assert proc.returncode == 0, proc.stderr
    got = read_tum(out)
    assert len(got) == 2 and np.array_equal(got.p_xyz[0], got.p_xyz[1])


def test_kitti_with_times(shared_data, tmp_path):
    out = tmp_path / 'k.txt'
    proc = cli('interpolate', shared_data / 'kitti_00/KITTI_00_gt.txt', '--times',
               shared_data / 'kitti_00/KITTI_00_gt_times.txt', '--rate', '1', '-o', out)
    assert proc.returncode == 0, proc.stderr
    assert len(read_tum(out)) == 471  # 470.58 s span, 1 Hz from the first stamp


def test_config_file_source(shared_data, tmp_path):
    params = tmp_path / 'p.yaml'
    params.write_text('pose_interp:\n  ros__parameters:\n    sources: [gt]\n    gt:\n'
                      '      topic: groundtruth\n      method: linear\n')
    out = tmp_path / 'o.txt'
    proc = cli('interpolate', shared_data / EVO_BAG, '--config', params, '--rate', '2', '-o',
               out)
    assert proc.returncode in (0, 1), proc.stderr
    assert 'method linear' in proc.stderr
    from pose_interp.io import bags
    src = bags.read_bag_poses(shared_data / EVO_BAG, 'groundtruth')
    got = read_tum(out)
    p, q = PoseSpline(src.t_ns, src.p_xyz, src.q_xyzw, method='linear').evaluate(got.t_ns)
    np.testing.assert_array_equal(got.p_xyz, p)
    bad = tmp_path / 'bad.yaml'
    bad.write_text('pose_interp:\n  ros__parameters:\n    sources: [gt]\n    gt:\n'
                   '      topic: groundtruth\n      method: cubic\n')
    line = _one_error_line(cli('interpolate', shared_data / EVO_BAG, '--config', bad, '--rate',
                               '2', '-o', tmp_path / 'o2.txt'))
    assert 'cubic' in line


def test_average_json_matches_core(shared_data):
    proc = cli('average', shared_data / EUROC, '--start', '1403715530.0', '--end',
               '1403715531.0', '--method', 'geodesic', '--json')
    assert proc.returncode == 0, proc.stderr
    record = json.loads(proc.stdout)
    src = read_trajectory(shared_data / EUROC)
    keep = (src.t_ns >= 1403715530 * 10**9) & (src.t_ns <= 1403715531 * 10**9)
    avg = average_poses(src.t_ns[keep], src.p_xyz[keep], src.q_xyzw[keep], method='geodesic')
    assert record['samples'] == int(keep.sum()) == 200
    np.testing.assert_allclose(record['p_xyz'], avg.p_xyz, rtol=0, atol=1e-12)
    np.testing.assert_allclose(record['q_xyzw'], avg.q_xyzw, rtol=0, atol=1e-12)
    assert record['outliers'] == avg.outliers
    text = cli('average', shared_data / EVO_BAG, '--topic', 'groundtruth', '--method', 'l1')
    assert text.returncode == 0 and 'mean q_xyzw' in text.stdout and 'outliers' in text.stdout
    empty = cli('average', shared_data / EUROC, '--start', '1.0', '--end', '2.0')
    assert 'no pose between' in _one_error_line(empty)


def test_evaluate_table_json_and_plot(shared_data, tmp_path):
    pytest.importorskip('matplotlib', reason='matplotlib is needed for --plot')
    plot = tmp_path / 'e.png'
    proc = cli('evaluate', shared_data / EUROC, '--every', '20', '--methods', 'linear',
               'spline', '--plot', plot)
    assert proc.returncode == 0, proc.stderr
    rows = {line.split()[0]: line.split() for line in proc.stdout.splitlines()[2:]}
    assert set(rows) == {'linear', 'spline', 'scipy'}
    # The cubic methods beat lerp+slerp on a 200 Hz recording decimated to 10 Hz.
    assert float(rows['spline'][1]) < float(rows['linear'][1])
    assert plot.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert _one_error_line(cli('evaluate', shared_data / EUROC, '--plot', plot))
    proc = cli('evaluate', shared_data / EUROC, '--every', '10', '--json')
    record = json.loads(proc.stdout)
    assert [r['method'] for r in record['results']] == ['linear', 'spline', 'scipy']


def test_info_bag_and_file(shared_data):
    proc = cli('info', shared_data / NAV2)
    assert proc.returncode == 0, proc.stderr
    assert 'map -> odom  (921)' in proc.stdout
    record = json.loads(cli('info', shared_data / EVO_BAG, '--json').stdout)
    counts = {t['topic']: t['count'] for t in record['topics']}
    assert counts == {'groundtruth': 12765, 'ORB-SLAM': 8362, 'S-PTAM': 5439}
    record = json.loads(cli('info', shared_data / EUROC, '--json').stdout)
    assert record['poses'] == 16702 and record['gaps'] == 0
    assert _one_error_line(cli('info', shared_data / 'no_such.mcap'))


def test_broken_bag_exit_2(shared_data, tmp_path):
    data = (shared_data / NAV2).read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:len(data) // 3])
    out = tmp_path / 'o.txt'
    line = _one_error_line(cli('interpolate', cut, '--topic', '/odom', '--rate', '1', '-o', out))
    assert str(cut) in line
    assert not out.exists()
    empty = tmp_path / 'empty.bag'
    empty.write_bytes(b'')
    assert str(empty) in _one_error_line(cli('info', empty))


def test_play_bad_input_exit_2(shared_data):
    assert "no topic '/nope'" in _one_error_line(
        cli('play', shared_data / TF_BAG, '--topics', '/nope'))
    assert 'positive' in _one_error_line(cli('play', shared_data / TF_BAG, '--rate', '0'))


def test_status_out_lists_every_stamp(shared_data, tmp_path):
    src = read_trajectory(shared_data / FR1)
    t = [src.t_ns[0] - 1, src.t_ns[3] + 7, src.t_ns[-1] + 10**9]
    out, status = tmp_path / 'o.txt', tmp_path / 's.txt'
    proc = cli('interpolate', shared_data / FR1, '--at', _stamps_file(tmp_path, t), '-o', out,
               '--status-out', status)
    assert proc.returncode == 1
    rows = [line.split() for line in status.read_text().splitlines()[1:]]
    assert [r[2] for r in rows] == ['OUT_OF_RANGE', 'OK', 'OUT_OF_RANGE']
    assert [r[0] for r in rows] == [seconds_text_from_ns(v) for v in t]
    again = cli('interpolate', shared_data / FR1, '--at', tmp_path / 'at.txt', '-o',
                tmp_path / 'new.txt', '--status-out', status)
    assert 'exists' in _one_error_line(again)
    assert not (tmp_path / 'new.txt').exists()


def test_play_invalid_ros2_name_needs_remap(shared_data):
    pytest.importorskip('rclpy', reason='play needs rclpy')
    line = _one_error_line(cli('play', shared_data / EVO_BAG, '--start-delay', '0',
                               '--linger', '0'))
    assert "'ORB-SLAM' is not a valid ROS 2 topic name" in line and '--remap' in line
    assert 'FROM:=TO' in _one_error_line(cli('play', shared_data / EVO_BAG, '--remap', 'x'))


def test_progress_bar_only_on_a_terminal(shared_data, tmp_path):
    args = [str(cli_exe()), 'interpolate', str(shared_data / EUROC), '--rate', '3000']
    code, seen = run_on_a_terminal([*args, '-o', str(tmp_path / 'tty.txt')], RUN_TIMEOUT_S)
    assert code == 0
    assert b'\rinterpolate: ' in seen and b'100%' in seen  # tqdm: pose_interp.cli.progress
    piped = cli(*args[1:], '-o', tmp_path / 'pipe.txt')
    assert piped.returncode == 0 and '\r' not in piped.stderr and '[' not in piped.stderr
    short = cli('interpolate', shared_data / EUROC, '--rate', '10', '-o', tmp_path / 's.txt')
    assert '\r' not in short.stderr


def test_play_loop_is_bounded(shared_data):
    pytest.importorskip('rclpy', reason='play needs rclpy')
    proc = subprocess.run(
        ['timeout', '-k', '5', '60', str(cli_exe()), 'play', str(shared_data / TF_BAG), '--rate',
         '100', '--loop', '--max-loops', '2', '--start-delay', '0', '--linger', '0'],
        capture_output=True, text=True, timeout=70)
    assert proc.returncode == 0, proc.stderr
    assert 'published 1036 messages on 2 topics in 2 pass(es)' in proc.stderr


def test_config_file_judged_as_the_node_judges_it(shared_data, tmp_path):
    """A misspelled key in a source's block and an integer double are refused, as by the node."""
    head = ('pose_interp:\n  ros__parameters:\n    sources: [gt]\n    gt:\n'
            '      topic: groundtruth\n')
    cases = [('      methd: linear\n', "gt.methd (did you mean 'gt.method'?)"),
             ('      window_s: 30\n', 'gt.window_s must be a double: write 30.0, not 30')]
    for k, (line, expected) in enumerate(cases):
        params = tmp_path / f'bad{k}.yaml'
        params.write_text(head + line)
        out = tmp_path / f'o{k}.txt'
        proc = cli('interpolate', shared_data / EVO_BAG, '--config', params, '--rate', '2',
                   '-o', out)
        assert proc.returncode == 2 and expected in _one_error_line(proc), proc.stderr
        assert not out.exists()
    # outside the node's own blocks: a warning naming the nearest known name, and the run goes on
    params = tmp_path / 'warn.yaml'
    params.write_text(head.replace('    sources:', '    max_stampz: 5\n    sources:'))
    proc = cli('interpolate', shared_data / EVO_BAG, '--config', params, '--rate', '2',
               '-o', tmp_path / 'ok.txt')
    assert proc.returncode in (0, 1), proc.stderr
    assert "max_stampz (did you mean 'max_stamps'?)" in proc.stderr
