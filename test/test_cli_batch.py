"""
Many inputs in one ``pose-interp`` run: discovery, output rules, failures, and Dask.

The Dask tests use a real ``distributed.LocalCluster`` of worker processes over TCP on loopback
(127.0.0.1, dashboard off), started by the test or by the command (``--jobs 2``), each bounded
by the subprocess timeout; outputs are compared byte for byte with a serial run.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import subprocess

import pytest

from pose_interp.io.errors import InputFileError, OutputExistsError
from pose_interp.io.inputs import expand_inputs, plan_outputs

from helpers import cli_exe

# Eight real inputs of four kinds (TUM, EuRoC CSV, ROS 1 bag, rosbag2 folder, bare MCAP),
# linked into one folder under names of the test's choosing.
FLEET = {
    'fr1_gt.txt': 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-groundtruth.txt',
    'fr1_slam.txt': 'tum_rgbd_fr1xyz_fr2desk/freiburg1_xyz-rgbdslam.txt',
    'fr2_desk.txt': 'tum_rgbd_fr1xyz_fr2desk/fr2_desk_groundtruth.txt',
    'euroc_gt.csv': 'euroc_v102/V102_groundtruth.csv',
    'euroc_est.txt': 'euroc_v102/V102.txt',
    'evo.bag': 'evo_ros_example_bag/ROS_example.bag',
    'evo_rosbag2': 'evo_ros_example_bag/derived/ROS_example_mcap',
    'evo_bare.mcap': 'evo_ros_example_bag/derived/ROS_example_mcap/ROS_example_mcap.mcap',
}
# Some inputs have gaps (fr2_desk dropouts, the evo ground truth): partial, allowed.
RUN_ARGS = ('--rate', '20', '--topic', 'groundtruth', '--allow-partial')
# Loaded 2-core machine, cluster start-up included: a liveness bound, not a speed claim.
RUN_TIMEOUT_S = 400
CLUSTER_TIMEOUT_S = 60


def cli(*args, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([str(cli_exe()), *map(str, args)], capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S, env=env)


def _fleet(shared_data: Path, folder: Path, names=tuple(FLEET)) -> Path:
    folder.mkdir()
    for name in names:
        (folder / name).symlink_to(shared_data / FLEET[name])
    return folder


def _outputs(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_discovery_folder_glob_and_rosbag2_folder(shared_data, tmp_path):
    fleet = _fleet(shared_data, tmp_path / 'fleet')
    (fleet / 'README.md').write_text('not an input\n')
    (fleet / '.hidden.txt').write_text('not an input either\n')
    found = expand_inputs([fleet])
    assert found.batch
    assert [p.name for p in found.paths] == sorted(FLEET)
    # A rosbag2 folder is one input, never looked into.
    single = expand_inputs([fleet / 'evo_rosbag2'])
    assert not single.batch and single.paths == (fleet / 'evo_rosbag2',)
    # A glob is a batch even when it matches one input; duplicates go.
    one = expand_inputs([str(fleet / '*.csv'), str(fleet / 'euroc_gt.csv')])
    assert one.batch and [p.name for p in one.paths] == ['euroc_gt.csv']
    # Two links to one file are two inputs (two outputs), not a duplicate.
    (tmp_path / 'second.csv').symlink_to(fleet / 'euroc_gt.csv')
    two = expand_inputs([fleet / 'euroc_gt.csv', tmp_path / 'second.csv'])
    assert [p.name for p in two.paths] == ['euroc_gt.csv', 'second.csv']
    with pytest.raises(InputFileError, match=r'\*\.db3: no input matches'):
        expand_inputs([str(fleet / '*.db3')])
    (tmp_path / 'empty').mkdir()
    with pytest.raises(InputFileError, match='no inputs in the folder'):
        expand_inputs([tmp_path / 'empty'])


def test_plan_refuses_collisions_and_existing(tmp_path):
    a, b = Path('x/a.bag'), Path('y/a.mcap')
    with pytest.raises(OutputExistsError, match=r'x/a.bag and y/a.mcap would both write'):
        plan_outputs([a, b], tmp_path / 'out', '.txt', force=False)
    (tmp_path / 'out').mkdir()
    (tmp_path / 'out' / 'a.txt').write_text('kept\n')
    with pytest.raises(OutputExistsError, match=r'a.txt: exists; pass --force'):
        plan_outputs([a], tmp_path / 'out', '.txt', force=False)
    assert plan_outputs([a], tmp_path / 'out', '.txt', force=True) == [tmp_path / 'out' / 'a.txt']


def test_collision_refused_before_any_work(shared_data, tmp_path):
    fleet = tmp_path / 'fleet'
    fleet.mkdir()
    (fleet / 'a.bag').symlink_to(shared_data / FLEET['evo.bag'])
    (fleet / 'a.mcap').symlink_to(shared_data / FLEET['evo_bare.mcap'])
    out = tmp_path / 'out'
    proc = cli('interpolate', fleet, '--rate', '5', '--topic', 'groundtruth', '-o', out)
    assert proc.returncode == 2, proc.stderr
    assert 'a.bag and' in proc.stderr and 'would both write' in proc.stderr
    assert 'Traceback' not in proc.stderr
    assert not out.exists()  # refused before the folder was even made


def test_serial_batch_equals_single_runs_and_keeps_outputs(shared_data, tmp_path):
    fleet = _fleet(shared_data, tmp_path / 'fleet', ('fr1_gt.txt', 'evo_rosbag2', 'evo.bag'))
    out = tmp_path / 'out'
    proc = cli('interpolate', fleet, *RUN_ARGS, '-o', out)
    assert proc.returncode == 0, proc.stderr
    for name, stem in (('fr1_gt.txt', 'fr1_gt'), ('evo_rosbag2', 'evo_rosbag2'),
                       ('evo.bag', 'evo')):
        single = tmp_path / f'{stem}.single.txt'
        # One input: bag options on a file are refused, as before; a batch applies them to
        # the bags only.
        args = RUN_ARGS if stem.startswith('evo') else ('--rate', '20', '--allow-partial')
        one = cli('interpolate', fleet / name, *args, '-o', single)
        assert one.returncode == 0, one.stderr
        assert (out / f'{stem}.txt').read_bytes() == single.read_bytes()
    assert '3 inputs:' in proc.stderr and 'partial' in proc.stderr  # the evo gaps
    # Again without --force: refused, nothing touched; with --force: the same bytes.
    before = _outputs(out)
    again = cli('interpolate', fleet, *RUN_ARGS, '-o', out)
    assert again.returncode == 2 and 'exists (and 2 more); pass --force' in again.stderr
    assert _outputs(out) == before
    forced = cli('interpolate', fleet, *RUN_ARGS, '-o', out, '--force')
    assert forced.returncode == 0 and _outputs(out) == before


def test_partial_exit_code_and_allow_partial(shared_data, tmp_path):
    fleet = _fleet(shared_data, tmp_path / 'fleet', ('fr1_gt.txt', 'fr2_desk.txt'))
    strict = cli('interpolate', fleet, '--rate', '20', '-o', tmp_path / 'strict')
    assert strict.returncode == 1, strict.stderr  # fr2_desk's dropouts: the worst is partial
    row = next(line for line in strict.stderr.splitlines() if line.startswith('fr2_desk.txt'))
    assert 'partial' in row and 'stamps served' in row
    allowed = cli('interpolate', fleet, '--rate', '20', '--allow-partial', '-o',
                  tmp_path / 'allowed')
    assert allowed.returncode == 0, allowed.stderr
    assert 'partial' in allowed.stderr  # the summary still says which
    assert _outputs(tmp_path / 'strict') == _outputs(tmp_path / 'allowed')


def test_info_and_evaluate_many_inputs_json(shared_data, tmp_path):
    fleet = _fleet(shared_data, tmp_path / 'fleet', ('fr1_gt.txt', 'euroc_gt.csv',
                                                     'evo_rosbag2'))
    info = cli('info', fleet, '--json')
    assert info.returncode == 0, info.stderr
    items = json.loads(info.stdout)
    assert [Path(i['path']).name for i in items] == ['euroc_gt.csv', 'evo_rosbag2', 'fr1_gt.txt']
    plots = tmp_path / 'plots'
    ev = cli('evaluate', fleet / 'fr1_gt.txt', fleet / 'euroc_gt.csv', '--json', '--plot', plots)
    assert ev.returncode == 0, ev.stderr
    assert [Path(i['input']).name for i in json.loads(ev.stdout)] == ['fr1_gt.txt',
                                                                      'euroc_gt.csv']
    assert sorted(p.name for p in plots.iterdir()) == ['euroc_gt.png', 'fr1_gt.png']


@pytest.fixture
def local_cluster():
    """A real LocalCluster: 2 worker processes, TCP on 127.0.0.1, no dashboard."""
    distributed = pytest.importorskip('distributed', reason='dask distributed is not installed')
    import logging

    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host='127.0.0.1',
        dashboard_address=None, silence_logs=logging.ERROR, timeout=CLUSTER_TIMEOUT_S)
    try:
        assert cluster.scheduler_address.startswith('tcp://127.0.0.1:')
        yield cluster
    finally:
        cluster.close(timeout=CLUSTER_TIMEOUT_S)


def test_eight_inputs_on_a_local_cluster_equal_serial(shared_data, tmp_path, local_cluster):
    fleet = _fleet(shared_data, tmp_path / 'fleet')
    serial = cli('interpolate', fleet, *RUN_ARGS, '-o', tmp_path / 'serial')
    assert serial.returncode == 0, serial.stderr
    # By address (as for a remote cluster), and by the environment variable.
    env = dict(os.environ, DASK_SCHEDULER_ADDRESS=local_cluster.scheduler_address)
    dask = cli('interpolate', fleet, *RUN_ARGS, '-o', tmp_path / 'dask', env=env)
    assert dask.returncode == 0, dask.stderr
    assert local_cluster.scheduler_address in dask.stderr  # the summary says where it ran
    expected = _outputs(tmp_path / 'serial')
    assert len(expected) == 8
    assert _outputs(tmp_path / 'dask') == expected
    # The same by --scheduler, for evaluate's printed tables (input order kept).
    ev_serial = cli('evaluate', fleet / 'fr1_gt.txt', fleet / 'euroc_gt.csv', '--every', '10')
    ev_dask = cli('evaluate', fleet / 'fr1_gt.txt', fleet / 'euroc_gt.csv', '--every', '10',
                  '--scheduler', local_cluster.scheduler_address)
    assert ev_serial.returncode == 0 and ev_dask.returncode == 0, ev_dask.stderr
    assert ev_dask.stdout.replace(str(fleet.absolute()), str(fleet)) == ev_serial.stdout


def test_corrupt_input_reported_others_written_jobs_2(shared_data, tmp_path):
    pytest.importorskip('distributed', reason='dask distributed is not installed')
    names = [n for n in FLEET if n != 'euroc_est.txt']
    fleet = _fleet(shared_data, tmp_path / 'fleet', names)
    (fleet / 'broken.mcap').write_bytes(b'\x89MCAP0\r\n' + b'\x00garbage' * 64)
    serial = cli('interpolate', fleet, *RUN_ARGS, '-o', tmp_path / 'serial')
    dask = cli('interpolate', fleet, *RUN_ARGS, '-o', tmp_path / 'dask', '--jobs', '2')
    for proc in (serial, dask):
        assert proc.returncode == 2, proc.stderr
        assert 'Traceback' not in proc.stderr
        row = next(line for line in proc.stderr.splitlines() if line.startswith('broken.mcap'))
        assert 'failed' in row and 'cannot open as a bag' in row
        assert '8 inputs:' in proc.stderr and '1 failed' in proc.stderr
    written = _outputs(tmp_path / 'dask')
    assert len(written) == 7 and 'broken.txt' not in written
    assert written == _outputs(tmp_path / 'serial')
    assert not [p for p in (tmp_path / 'dask').iterdir() if p.name.startswith('.')]


def test_unreachable_scheduler_is_one_line(shared_data, tmp_path):
    pytest.importorskip('distributed', reason='dask distributed is not installed')
    fleet = _fleet(shared_data, tmp_path / 'fleet', ('fr1_gt.txt', 'euroc_gt.csv'))
    # Port 9 (discard) on loopback: nothing listens, the connection is refused at once.
    proc = cli('interpolate', fleet, '--rate', '5', '-o', tmp_path / 'out', '--scheduler',
               'tcp://127.0.0.1:9')
    assert proc.returncode == 2, proc.stderr
    assert 'Traceback' not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if 'error' in line]
    assert len(errors) == 1 and 'cannot reach the Dask scheduler at tcp://127.0.0.1:9' in errors[0]
