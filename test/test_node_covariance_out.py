"""
Covariance out of the node: the services, the rate and trigger outputs, ``call --covariance``.

``get_pose`` / ``get_poses`` with ``with_covariance``, and the ``PoseWithCovarianceStamped``
beside a rate or trigger output (``publish_covariance``).

In-process (real rclpy and DDS, a private Context per test), and ``pose-interp call
--covariance`` against the node started as a process. The sources are fed
``PoseWithCovarianceStamped`` samples with a distinct covariance each: at a sample's stamp an
interpolating method gives that sample's covariance back (1e-12); a ``PoseStamped`` source has
none (NaN in the services, all zeros, ROS's "unknown", in a published message).
"""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped  # noqa: E402
from test_node import SPIN_TIMEOUT_S  # noqa: E402

from pose_interp.core import status as st  # noqa: E402
from pose_interp.io.stamps import seconds_text_from_ns  # noqa: E402
from pose_interp.ros import conversions as conv  # noqa: E402
from pose_interp.ros.client import PoseInterpClient, covariance_rows, wait_for  # noqa: E402
from pose_interp.ros.qos import publisher_profile  # noqa: E402

from helpers import (  # noqa: E402
    NS_PER_S,
    cli_exe,
    client_node,
    helix_samples,
    start_node_process,
    stop_process,
    wait_until_held,
)

TOLERANCE = 1e-12
SAMPLES = 40
START_TIMEOUT_S = 20.0
STOP_TIMEOUT_S = 5.0
CALL_TIMEOUT_S = 10.0
RUN_TIMEOUT_S = 60


def sample_covariances(n: int, rng) -> np.ndarray:
    """(n, 6, 6) distinct covariances, exactly symmetric and positive definite."""
    a = rng.normal(size=(n, 6, 6))
    cov = 1e-3 * a @ np.swapaxes(a, 1, 2) + 1e-4 * np.eye(6)
    return 0.5 * (cov + np.swapaxes(cov, 1, 2))


def pose_cov_message(t_ns: int, frame: str, p, q, cov) -> PoseWithCovarianceStamped:
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = conv.ns_to_stamp(int(t_ns))
    msg.header.frame_id = frame
    conv.fill_pose(msg.pose.pose, p, q)
    msg.pose.covariance = np.asarray(cov, dtype=np.float64).reshape(36)
    return msg


def feed_with_covariance(h, source: str, topic: str, t_ns, p, q, cov) -> None:
    """Publish PoseWithCovarianceStamped samples; spin until the node has them all."""
    pub = h.publisher(topic, PoseWithCovarianceStamped)
    state = h.node.sources[source]
    target = state.received + len(t_ns)
    for i in range(len(t_ns)):
        pub.publish(pose_cov_message(t_ns[i], 'world', p[i], q[i], cov[i]))
    wait_for(h.executor, lambda: state.received >= target, SPIN_TIMEOUT_S,
             f'{len(t_ns)} samples on {topic}')


def cov_params() -> dict:
    return {'sources': ['lin', 'spl', 'plain'], 'diagnostics_rate_hz': 0.0,
            'lin.topic': '/cov_test/lin', 'lin.type': 'PoseWithCovarianceStamped',
            'lin.method': 'linear',
            'spl.topic': '/cov_test/spl', 'spl.type': 'PoseWithCovarianceStamped',
            'plain.topic': '/cov_test/plain', 'plain.method': 'linear'}


def test_get_pose_and_get_poses_give_the_samples_covariance_back(make_harness, rng):
    h = make_harness(cov_params())
    t, p, q = helix_samples(SAMPLES)
    cov = sample_covariances(SAMPLES, rng)
    feed_with_covariance(h, 'lin', '/cov_test/lin', t, p, q, cov)
    feed_with_covariance(h, 'spl', '/cov_test/spl', t, p, q, cov)
    h.feed('plain', '/cov_test/plain', t, p, q)
    inner = np.arange(2, SAMPLES - 2)
    past = int(t[-1]) + 10 * NS_PER_S
    for source in ('lin', 'spl'):
        # two stamps: the store's scalar path; all inner samples and one past the end: its
        # array path
        for idx in ([5, 12], inner):
            stamps = [int(v) for v in t[idx]] + [past]
            single = h.client.get_pose(source, stamps, with_covariance=True)
            packed = h.client.get_poses(source, stamps, with_covariance=True)
            assert single.success and packed.response.success, single.message
            got_single = covariance_rows(single.covariances)
            assert got_single.shape == packed.cov.shape == (len(stamps), 6, 6)
            np.testing.assert_allclose(got_single[:-1], cov[idx], rtol=0, atol=TOLERANCE)
            np.testing.assert_allclose(packed.cov[:-1], cov[idx], rtol=0, atol=TOLERANCE)
            assert packed.status[-1] == st.OUT_OF_RANGE
            assert np.isnan(packed.cov[-1]).all() and np.isnan(got_single[-1]).all()
        # between the samples: a covariance (the core's propagation), the same from both
        mid = [int(v) for v in (t[:-1] + np.diff(t) // 3)[3:9]]
        single = covariance_rows(h.client.get_pose(source, mid, with_covariance=True)
                                 .covariances)
        packed = h.client.get_poses(source, mid, with_covariance=True).cov
        assert np.isfinite(packed).all(), source
        np.testing.assert_allclose(single, packed, rtol=0, atol=TOLERANCE)
        np.testing.assert_allclose(packed, np.swapaxes(packed, 1, 2), rtol=0, atol=TOLERANCE)
    # a PoseStamped source has none: NaN at every stamp, poses as ever
    stamps = [int(v) for v in t[inner]]
    packed = h.client.get_poses('plain', stamps, with_covariance=True)
    assert np.all(packed.status == st.OK) and np.isnan(packed.cov).all()
    single = h.client.get_pose('plain', stamps[:2], with_covariance=True)
    assert np.isnan(covariance_rows(single.covariances)).all()
    assert covariance_rows(single.covariances).shape == (2, 6, 6)
    # not asked: empty, as before the field existed
    assert len(h.client.get_pose('lin', stamps[:2]).covariances) == 0
    plain = h.client.get_poses('lin', stamps)
    assert plain.cov is None and len(plain.response.covariances) == 0


def test_rate_and_trigger_outputs_publish_the_covariance_beside_the_pose(make_harness, rng):
    from std_msgs.msg import Header
    params = cov_params()
    # 10 Hz samples and 0.1 s delay: the rate output's newest stamp is the sample before last
    params.update({'outputs': ['out'], 'out.source': 'lin', 'out.rate_hz': 50.0,
                   'out.delay_s': 0.1, 'out.publish_covariance': True,
                   'triggers': ['cam', 'cam_plain'],
                   'cam.source': 'lin', 'cam.topic': '/cov_test/cam', 'cam.type': 'Header',
                   'cam.qos': 'reliable', 'cam.publish_covariance': True,
                   'cam_plain.source': 'plain', 'cam_plain.topic': '/cov_test/cam',
                   'cam_plain.type': 'Header', 'cam_plain.qos': 'reliable',
                   'cam_plain.publish_covariance': True,
                   'cam_plain.covariance_topic': '/cov_test/plain_with_cov'})
    h = make_harness(params)
    got = {'pose': [], 'cov': [], 'cam': [], 'cam_cov': [], 'plain_cov': []}
    for key, msg_type, topic in (
            ('pose', PoseStamped, '/pose_interp/out/pose'),
            ('cov', PoseWithCovarianceStamped, '/pose_interp/out/pose/with_covariance'),
            ('cam', PoseStamped, '/pose_interp/cam/pose'),
            ('cam_cov', PoseWithCovarianceStamped, '/pose_interp/cam/pose/with_covariance'),
            ('plain_cov', PoseWithCovarianceStamped, '/cov_test/plain_with_cov')):
        h.driver.create_subscription(msg_type, topic, lambda m, k=key: got[k].append(m), 50)
    t, p, q = helix_samples(SAMPLES)
    cov = sample_covariances(SAMPLES, rng)
    feed_with_covariance(h, 'lin', '/cov_test/lin', t, p, q, cov)
    h.feed('plain', '/cov_test/plain', t, p, q)
    target = int(t[-2])
    wait_for(h.executor, lambda: got['cov'] and got['pose']
             and conv.stamp_to_ns(got['cov'][-1].header.stamp) == target
             and conv.stamp_to_ns(got['pose'][-1].header.stamp) == target, SPIN_TIMEOUT_S,
             lambda: f'the rate output at {target}, got '
                     f'{[conv.stamp_to_ns(m.header.stamp) for m in got["cov"]]}')
    last = got['cov'][-1]
    np.testing.assert_allclose(np.reshape(last.pose.covariance, (6, 6)), cov[-2], rtol=0,
                               atol=TOLERANCE)
    assert last.header.frame_id == got['pose'][-1].header.frame_id == 'world'
    pose = got['pose'][-1].pose
    assert conv.pose_tuple(last.pose.pose) == conv.pose_tuple(pose)
    # one per tick like the pose: the same stamps, in order
    stamps = [conv.stamp_to_ns(m.header.stamp) for m in got['cov']]
    assert stamps == sorted(set(stamps))
    # a trigger at a sample's stamp: that sample's covariance; on the PoseStamped source all
    # zeros (ROS's "covariance unknown"), never NaN
    cam = h.publisher('/cov_test/cam', Header, depth=10)
    cam.publish(Header(stamp=conv.ns_to_stamp(int(t[7])), frame_id='cam'))
    wait_for(h.executor, lambda: got['cam_cov'] and got['plain_cov'] and got['cam'],
             SPIN_TIMEOUT_S, 'the trigger poses with covariance')
    msg = got['cam_cov'][0]
    assert conv.stamp_to_ns(msg.header.stamp) == int(t[7])
    np.testing.assert_allclose(np.reshape(msg.pose.covariance, (6, 6)), cov[7], rtol=0,
                               atol=TOLERANCE)
    assert conv.pose_tuple(msg.pose.pose) == conv.pose_tuple(got['cam'][0].pose)
    plain = got['plain_cov'][0]
    assert conv.stamp_to_ns(plain.header.stamp) == int(t[7])
    assert np.all(np.asarray(plain.pose.covariance) == 0.0)
    np.testing.assert_allclose(conv.pose_tuple(plain.pose.pose)[0], p[7], rtol=0, atol=1e-9)


def call(*args) -> subprocess.CompletedProcess:
    return subprocess.run([str(cli_exe()), 'call', *map(str, args)], capture_output=True,
                          text=True, timeout=RUN_TIMEOUT_S)


def test_call_covariance_against_the_node_process(tmp_path, rng):
    params = tmp_path / 'cov.yaml'
    params.write_text(
        'pose_interp:\n  ros__parameters:\n    sources: [amcl, pose]\n'
        '    amcl:\n      topic: /cov_call/amcl\n      type: PoseWithCovarianceStamped\n'
        f'      method: linear\n      window_s: 1000.0\n      qos_depth: {SAMPLES + 10}\n'
        '    pose:\n      topic: /cov_call/pose\n      window_s: 1000.0\n'
        f'      qos_depth: {SAMPLES + 10}\n')
    t, p, q = helix_samples(SAMPLES)
    cov = sample_covariances(SAMPLES, rng)
    proc = start_node_process(params)
    try:
        with client_node('pose_interp_cov_call_test') as (node, executor):
            client = PoseInterpClient(node, executor)
            client.wait_for_services(START_TIMEOUT_S)
            pubs = [node.create_publisher(PoseWithCovarianceStamped, '/cov_call/amcl',
                                          publisher_profile(SAMPLES + 10)),
                    node.create_publisher(PoseStamped, '/cov_call/pose',
                                          publisher_profile(SAMPLES + 10))]
            wait_for(executor, lambda: all(pub.get_subscription_count() > 0 for pub in pubs),
                     START_TIMEOUT_S, 'the node to subscribe')
            for k in range(SAMPLES):
                pubs[0].publish(pose_cov_message(t[k], 'map', p[k], q[k], cov[k]))
                pubs[1].publish(conv.pose_stamped(int(t[k]), 'map', p[k], q[k]))
            wait_until_held(client, 'amcl', int(t[-1]), START_TIMEOUT_S)
            wait_until_held(client, 'pose', int(t[-1]), START_TIMEOUT_S)
            asked = [int(t[3]), int(t[20]) + 50_000_000, int(t[-1]) + 10 * NS_PER_S]
            tokens = [seconds_text_from_ns(v) for v in asked]
            direct = client.get_poses('amcl', asked, with_covariance=True)
            answers = {}
            for op in ('get_pose', 'get_poses'):
                run = call(op, '--source', 'amcl', '--at', *tokens, '--covariance', '--json',
                           '--timeout', CALL_TIMEOUT_S)
                assert run.returncode == 1, run.stderr  # the last stamp is past the data
                answers[op] = json.loads(run.stdout)
                # JSON has no NaN: a covariance is null, or numbers (null for a NaN entry)
                for row in answers[op]['poses']:
                    assert row['covariance'] is None or all(
                        v is None or np.isfinite(v) for v in row['covariance']), row
            plain = call('get_poses', '--source', 'pose', '--at', tokens[0], '--covariance',
                         '--json', '--timeout', CALL_TIMEOUT_S)
            table = call('get_pose', '--source', 'amcl', '--at', *tokens[:2], '--covariance',
                         '--timeout', CALL_TIMEOUT_S)
            refused = call('get_average', '--source', 'amcl', '--at', tokens[0],
                           '--covariance', '--timeout', CALL_TIMEOUT_S)
    finally:
        code, _, err, stopped = stop_process(proc, STOP_TIMEOUT_S)
        assert stopped and code == 0, err
    for op, answer in answers.items():
        rows = answer['poses']
        np.testing.assert_allclose(np.reshape(rows[0]['covariance'], (6, 6)), cov[3], rtol=0,
                                   atol=TOLERANCE, err_msg=op)
        np.testing.assert_allclose(rows[1]['covariance'], direct.cov[1].reshape(36), rtol=0,
                                   atol=TOLERANCE, err_msg=op)
        assert rows[2]['status_name'] == 'OUT_OF_RANGE' and rows[2]['covariance'] is None
    assert plain.returncode == 0, plain.stderr
    assert json.loads(plain.stdout)['poses'][0]['covariance'] is None
    assert table.returncode == 0, table.stderr
    lines = table.stdout.splitlines()
    block = lines.index(tokens[0], 3)  # under the table: the stamp, then 6 rows of 6
    first_row = [float(v) for v in lines[block + 1].split()]
    np.testing.assert_allclose(first_row, cov[3][0], rtol=1e-4)
    assert refused.returncode == 2 and '--covariance is for get_pose and get_poses' in (
        refused.stderr)


def test_node_and_offline_give_the_same_covariances(make_harness, rng, tmp_path):
    """The node's get_poses and ``interpolate --covariance`` on a bag of the same samples."""
    from test_cli_covariance import write_cov_bag

    from pose_interp.io import bags

    from helpers import write_stamps_file

    h = make_harness(cov_params())
    t, p, q = helix_samples(SAMPLES)
    cov = sample_covariances(SAMPLES, rng)
    feed_with_covariance(h, 'lin', '/cov_test/lin', t, p, q, cov)
    feed_with_covariance(h, 'spl', '/cov_test/spl', t, p, q, cov)
    bag = write_cov_bag(tmp_path / 'same', bags.POSE_COV_STAMPED, t, p, q, cov)
    asked = np.sort(rng.integers(int(t[0]), int(t[-1]), 200))
    at = write_stamps_file(tmp_path / 'at.txt', asked)
    for source, method in (('lin', 'linear'), ('spl', 'spline')):
        node = h.client.get_poses(source, asked, with_covariance=True)
        assert np.all(node.status == st.OK), node.response.message
        out = tmp_path / f'{source}.txt'
        run = subprocess.run([str(cli_exe()), 'interpolate', str(bag), '--at', str(at), '-o',
                              str(out), '--method', method, '--covariance'],
                             capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
        assert run.returncode == 0, run.stderr
        rows = np.genfromtxt(tmp_path / f'{source}.cov.csv', delimiter=',', skip_header=1)
        offline = rows[:, 1:].reshape(-1, 6, 6)
        assert np.isfinite(offline).all()
        np.testing.assert_allclose(node.cov, offline, rtol=0, atol=TOLERANCE, err_msg=source)


def test_a_chain_composes_its_links_covariances(make_harness, rng):
    # a chain map -> odom (PoseWithCovarianceStamped, with covariances) -> base_link
    # (PoseStamped, none): its covariance is the first link's carried through the exact second
    # one (core.covariance.compose_covariance, the Monte Carlo of test_covariance_chain.py);
    # a chain over the second link alone has none (NaN)
    from pose_interp.core.covariance import compose_covariance

    h = make_harness({
        'sources': ['loc', 'odo', 'cam', 'base'], 'diagnostics_rate_hz': 0.0,
        'loc.topic': '/cov_chain/loc', 'loc.type': 'PoseWithCovarianceStamped',
        'loc.parent_frame': 'map', 'loc.child_frame': 'odom', 'loc.window_s': 600.0,
        'odo.topic': '/cov_chain/odo', 'odo.parent_frame': 'odom',
        'odo.child_frame': 'base_link', 'odo.window_s': 600.0,
        'cam.type': 'chain', 'cam.parent_frame': 'map', 'cam.child_frame': 'base_link',
        'cam.window_s': 600.0,
        'base.type': 'chain', 'base.parent_frame': 'odom', 'base.child_frame': 'base_link',
        'base.window_s': 600.0})
    t, p, q = helix_samples(SAMPLES)
    cov = sample_covariances(SAMPLES, rng)
    pub = h.publisher('/cov_chain/loc', PoseWithCovarianceStamped)
    state = h.node.sources['loc']
    for i in range(SAMPLES):
        pub.publish(pose_cov_message(t[i], 'map', 0.3 * p[i], q[i], cov[i]))
    wait_for(h.executor, lambda: state.received >= SAMPLES, SPIN_TIMEOUT_S, 'loc samples')
    h.feed('odo', '/cov_chain/odo', t, p[::-1].copy(), q[::-1].copy(), frame_id='odom')
    stamps = [int(v) for v in (t[:-1] + np.diff(t) // 3)[2:30]]
    chain = h.client.get_poses('cam', stamps, with_covariance=True)
    loc = h.client.get_poses('loc', stamps, with_covariance=True)
    odo = h.client.get_poses('odo', stamps, with_covariance=True)
    assert chain.response.success and np.all(chain.status == st.OK)
    assert np.isfinite(chain.cov).all() and np.isnan(odo.cov).all()
    want = compose_covariance(loc.p, loc.q, loc.cov, odo.p, None)
    np.testing.assert_allclose(chain.cov, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())
    # the single-stamp service (the chain's scalar path) gives the same
    single = covariance_rows(h.client.get_pose('cam', stamps[:3], with_covariance=True)
                             .covariances)
    np.testing.assert_allclose(single, chain.cov[:3], rtol=1e-9,
                               atol=1e-12 * np.abs(want).max())
    none = h.client.get_poses('base', stamps, with_covariance=True)
    assert np.all(none.status == st.OK) and np.isnan(none.cov).all()
