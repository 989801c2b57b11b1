"""
``pose-interp interpolate --covariance`` on real bags written with rosbags.

The input bags hold PoseWithCovarianceStamped (and Odometry) with a distinct covariance per
message, one of them all zeros (ROS's "unknown"); the MCAP output is read back with the mcap
library and its ROS 2 decoder (an independent reader), the text output's CSV with numpy. At a
sample's stamp the interpolating methods give that sample's covariance back (1e-12).
"""

from __future__ import annotations

from pathlib import Path
import subprocess

import numpy as np
import pytest

from pose_interp.io import bags
from pose_interp.io.trajectory_files import COVARIANCE_CSV_HEADER, read_tum, write_tum

from helpers import cli_exe, helix_samples, write_stamps_file

TOLERANCE = 1e-12
SAMPLES = 30
UNKNOWN = 7  # the message whose covariance is all zeros
RUN_TIMEOUT_S = 120


def cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([str(cli_exe()), *map(str, args)], capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S)


def sample_covariances(n: int, rng) -> np.ndarray:
    a = rng.normal(size=(n, 6, 6))
    cov = 1e-3 * a @ np.swapaxes(a, 1, 2) + 1e-4 * np.eye(6)
    return 0.5 * (cov + np.swapaxes(cov, 1, 2))


def write_cov_bag(path: Path, msgtype: str, t_ns, p, q, cov, topic: str = '/amcl') -> Path:
    """A rosbag2 (MCAP) bag of ``msgtype`` (PoseWithCovarianceStamped or Odometry), rosbags."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types = store.types
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        con = writer.add_connection(topic, msgtype, typestore=store)
        for i, stamp in enumerate(t_ns.tolist()):
            sec, nanosec = divmod(stamp, 10**9)
            header = types['std_msgs/msg/Header'](
                stamp=types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec),
                frame_id='map')
            pose = types['geometry_msgs/msg/PoseWithCovariance'](
                pose=types['geometry_msgs/msg/Pose'](
                    position=types['geometry_msgs/msg/Point'](x=p[i, 0], y=p[i, 1], z=p[i, 2]),
                    orientation=types['geometry_msgs/msg/Quaternion'](
                        x=q[i, 0], y=q[i, 1], z=q[i, 2], w=q[i, 3])),
                covariance=np.ascontiguousarray(cov[i].reshape(36)))
            if msgtype == bags.ODOMETRY:
                twist = types['geometry_msgs/msg/TwistWithCovariance'](
                    twist=types['geometry_msgs/msg/Twist'](
                        linear=types['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0),
                        angular=types['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0)),
                    covariance=np.zeros(36))
                msg = types[msgtype](header=header, child_frame_id='base_link', pose=pose,
                                     twist=twist)
            else:
                msg = types[msgtype](header=header, pose=pose)
            writer.write(con, stamp, store.serialize_cdr(msg, msgtype))
    return path


@pytest.fixture
def cov_bag(tmp_path, rng):
    t, p, q = helix_samples(SAMPLES)
    cov = sample_covariances(SAMPLES, rng)
    cov[UNKNOWN] = 0.0
    return write_cov_bag(tmp_path / 'amcl_bag', bags.POSE_COV_STAMPED, t, p, q, cov), t, cov


def read_mcap_covariances(path: Path, topic: str):
    """``(schema name, stamps, (N, 6, 6))`` of a topic, by the mcap library and its decoder."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    names, stamps, covs = set(), [], []
    with open(path, 'rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for schema, _, _, msg in reader.iter_decoded_messages(topics=[topic]):
            names.add(schema.name)
            stamps.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
            covs.append(np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6))
    return names, np.array(stamps, dtype=np.int64), np.array(covs)


def test_reading_a_bag_keeps_each_messages_covariance(cov_bag):
    path, t, cov = cov_bag
    traj = bags.read_bag_poses(path)
    assert traj.covariance.shape == (SAMPLES, 6, 6)
    keep = np.arange(SAMPLES) != UNKNOWN
    np.testing.assert_array_equal(traj.covariance[keep], cov[keep])
    assert np.isnan(traj.covariance[UNKNOWN]).all()  # all zeros: none, the pose is kept
    assert traj.covariance_dropped == {'covariance_unknown': 1}
    assert len(traj) == SAMPLES


def test_interpolate_covariance_to_text_and_csv(cov_bag, tmp_path):
    path, t, cov = cov_bag
    mid = t[:-1] + np.diff(t) // 2
    asked = np.concatenate([t[2:12], mid[14:18], [t[-1] + 10**10]])
    at = write_stamps_file(tmp_path / 'at.txt', asked)
    out = tmp_path / 'poses.txt'
    run = cli('interpolate', path, '--at', at, '-o', out, '--method', 'linear', '--covariance')
    assert run.returncode == 1, run.stderr  # the last stamp is past the data
    assert '1 covariance_unknown' in run.stderr
    csv = tmp_path / 'poses.cov.csv'
    assert csv.read_text().splitlines()[0] == COVARIANCE_CSV_HEADER
    rows = np.genfromtxt(csv, delimiter=',', skip_header=1)
    poses = read_tum(out)
    assert rows.shape == (len(asked) - 1, 37)
    # the stamps are written as the TUM file writes them: the rows join on the text
    assert [line.split(',')[0] for line in csv.read_text().splitlines()[1:]] == [
        line.split()[0] for line in out.read_text().splitlines()[1:]]
    np.testing.assert_array_equal(poses.t_ns, asked[:-1])
    got = rows[:, 1:].reshape(-1, 6, 6)
    on_samples = np.arange(2, 12)
    known = on_samples != UNKNOWN
    np.testing.assert_allclose(got[:10][known], cov[on_samples][known], rtol=0, atol=TOLERANCE)
    assert np.isnan(got[UNKNOWN - 2]).all()  # the sample without one: nan
    assert np.isfinite(got[10:]).all()  # between samples: propagated


def test_interpolate_covariance_to_mcap_reads_back_with_mcap(cov_bag, tmp_path):
    path, t, cov = cov_bag
    at = write_stamps_file(tmp_path / 'at.txt', t[3:20])
    out = tmp_path / 'with_cov.mcap'
    run = cli('interpolate', path, '--at', at, '-o', out, '--method', 'linear', '--covariance',
              '--output-topic', '/amcl/interpolated')
    assert run.returncode == 0, run.stderr
    names, stamps, got = read_mcap_covariances(out, '/amcl/interpolated')
    assert names == {bags.POSE_COV_STAMPED}
    np.testing.assert_array_equal(stamps, t[3:20])
    idx = np.arange(3, 20)
    known = idx != UNKNOWN
    np.testing.assert_allclose(got[known], cov[idx][known], rtol=0, atol=TOLERANCE)
    assert np.all(got[UNKNOWN - 3] == 0.0)  # none: all zeros, "unknown", never NaN
    assert not list(tmp_path.glob('*.cov.csv'))
    # and our own reader takes the zeros back for none
    again = bags.read_bag_poses(out)
    assert np.isnan(again.covariance[UNKNOWN - 3]).all()
    np.testing.assert_allclose(again.covariance[known], cov[idx][known], rtol=0,
                               atol=TOLERANCE)


def test_odometry_input_and_the_default_spline(tmp_path, rng):
    t, p, q = helix_samples(SAMPLES)
    cov = sample_covariances(SAMPLES, rng)
    path = write_cov_bag(tmp_path / 'odom_bag', bags.ODOMETRY, t, p, q, cov, topic='/odom')
    at = write_stamps_file(tmp_path / 'at.txt', t[5:25])
    out = tmp_path / 'odom.txt'
    csv = tmp_path / 'odom_cov.csv'
    run = cli('interpolate', path, '--at', at, '-o', out, '--covariance-out', csv)
    assert run.returncode == 0, run.stderr
    got = np.genfromtxt(csv, delimiter=',', skip_header=1)[:, 1:].reshape(-1, 6, 6)
    np.testing.assert_allclose(got, cov[5:25], rtol=0, atol=TOLERANCE)
    assert not (tmp_path / 'odom.cov.csv').exists()


def test_an_input_without_covariance_gives_nan_and_says_so(tmp_path):
    t, p, q = helix_samples(SAMPLES)
    tum = write_tum(tmp_path / 'in.txt', t, p, q)
    at = write_stamps_file(tmp_path / 'at.txt', t[5:8])
    run = cli('interpolate', tum, '--at', at, '-o', tmp_path / 'o.txt', '--covariance')
    assert run.returncode == 0, run.stderr
    assert 'carries no covariance' in run.stderr
    rows = np.genfromtxt(tmp_path / 'o.cov.csv', delimiter=',', skip_header=1)
    assert rows.shape == (3, 37) and np.isnan(rows[:, 1:]).all()


def test_a_failure_leaves_nothing_written(cov_bag, tmp_path):
    path, t, _ = cov_bag
    at = write_stamps_file(tmp_path / 'at.txt', t[3:9])
    out = tmp_path / 'poses.txt'
    # the covariance CSV exists: refused before anything is written
    (tmp_path / 'poses.cov.csv').write_text('mine\n')
    run = cli('interpolate', path, '--at', at, '-o', out, '--covariance')
    assert run.returncode == 2 and 'poses.cov.csv: exists' in run.stderr
    assert not out.exists() and (tmp_path / 'poses.cov.csv').read_text() == 'mine\n'
    # the last output cannot be written (its folder is missing): the pose file and the CSV
    # written before it are removed again
    (tmp_path / 'poses.cov.csv').unlink()
    run = cli('interpolate', path, '--at', at, '-o', out, '--covariance', '--status-out',
              tmp_path / 'missing' / 'status.txt')
    assert run.returncode == 2, run.stderr
    assert 'Traceback' not in run.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ['amcl_bag', 'at.txt']
    # --covariance-out is for a text output; a bag carries the covariance in its messages
    run = cli('interpolate', path, '--at', at, '-o', tmp_path / 'o.mcap', '--covariance-out',
              tmp_path / 'c.csv')
    assert run.returncode == 2 and 'PoseWithCovarianceStamped messages' in run.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ['amcl_bag', 'at.txt']


def test_several_inputs_each_get_their_csv(tmp_path, rng):
    t, p, q = helix_samples(SAMPLES)
    inputs = tmp_path / 'in'
    inputs.mkdir()
    covs = {}
    for name in ('one', 'two'):
        covs[name] = sample_covariances(SAMPLES, rng)
        write_cov_bag(inputs / name, bags.POSE_COV_STAMPED, t, p, q, covs[name])
    at = write_stamps_file(tmp_path / 'at.txt', t[4:9])
    out = tmp_path / 'out'
    run = cli('interpolate', inputs / 'one', inputs / 'two', '--at', at, '-o', out,
              '--method', 'linear', '--covariance')
    assert run.returncode == 0, run.stderr
    for name, cov in covs.items():
        rows = np.genfromtxt(out / f'{name}.cov.csv', delimiter=',', skip_header=1)
        np.testing.assert_allclose(rows[:, 1:].reshape(-1, 6, 6), cov[4:9], rtol=0,
                                   atol=TOLERANCE)
    # one --covariance-out for several inputs: refused before anything is written
    run = cli('interpolate', inputs / 'one', inputs / 'two', '--at', at, '-o',
              tmp_path / 'out2', '--covariance-out', tmp_path / 'c.csv')
    assert run.returncode == 2 and 'one file for 2 inputs' in run.stderr
    assert not (tmp_path / 'out2').exists() and not (tmp_path / 'c.csv').exists()
