"""
A source's ``N.time_offset_s``: its samples' stamps + the offset = the node's clock.

The store's rules without ROS (the sign, a runtime change moving the held samples), then the node
in-process (get_pose, get_poses, a rate output and a trigger on the shifted clock, runtime
changes through parameters) and the node as a process (the offset from a parameter file, and
changed over DDS through the node's own set_parameters service).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pose_interp.config import SourceConfig
from pose_interp.core import status as st
from pose_interp.core.errors import ConfigError
from pose_interp.core.spline import PoseSpline
from pose_interp.store import (
    DROP_OUT_OF_ORDER,
    DROP_STAMP_OUT_OF_RANGE,
    MAX_STAMP_NS,
    SourceState,
)

from helpers import NS_PER_S, helix_samples

OFFSET_S = 0.2371    # not a multiple of the sample spacing
OFFSET_NS = 237_100_000
START_TIMEOUT_S = 20.0
STOP_TIMEOUT_S = 5.0


def filled(config: SourceConfig, t_ns, p, q) -> SourceState:
    state = SourceState(config)
    for i in range(len(t_ns)):
        result = state.add(int(t_ns[i]), tuple(p[i]), tuple(q[i]), 'world', None)
        assert result.accepted, result
    return state


def close_poses(a, b, atol):
    np.testing.assert_allclose(a.p, b.p, rtol=0, atol=atol)
    sign = np.sign(np.sum(a.q * b.q, axis=1))[:, None]
    np.testing.assert_allclose(a.q * sign, b.q, rtol=0, atol=atol)


def test_the_offset_is_added_to_each_stamp():
    t_ns, p, q = helix_samples(50)
    config = SourceConfig(name='a', topic='/a', time_offset_s=OFFSET_S).validate()
    assert config.time_offset_ns == OFFSET_NS
    shifted = filled(config, t_ns, p, q)
    plain = filled(SourceConfig(name='a', topic='/a'), t_ns, p, q)
    assert shifted.oldest_ns == int(t_ns[0]) + OFFSET_NS
    assert shifted.newest_ns == int(t_ns[-1]) + OFFSET_NS
    # a sample's pose is found at its stamp + offset (the spline interpolates its samples)
    at_samples = shifted.query(t_ns[5:45] + OFFSET_NS)
    assert np.all(at_samples.status == st.OK)
    np.testing.assert_allclose(at_samples.p, p[5:45], rtol=0, atol=1e-9)
    # the whole curve moved by the offset, and nothing else changed
    t_eval = np.sort(np.random.default_rng(3).integers(int(t_ns[0]), int(t_ns[-1]), 200))
    close_poses(shifted.query(t_eval + OFFSET_NS), plain.query(t_eval), 1e-12)
    # not at the raw stamps: the first is now before the held samples
    assert shifted.query([int(t_ns[0])]).status[0] == st.OUT_OF_RANGE


@pytest.mark.parametrize('new_offset_s', [0.5123, -0.3333, 0.0])
def test_a_changed_offset_moves_the_held_samples_and_the_next_ones_line_up(new_offset_s):
    t_ns, p, q = helix_samples(80)
    config = SourceConfig(name='a', topic='/a', time_offset_s=OFFSET_S).validate()
    state = filled(config, t_ns[:40], p[:40], q[:40])
    state.query(t_ns[10:20] + OFFSET_NS)  # a spline exists and is then rebuilt
    moved = state.reconfigure(replace(config, time_offset_s=new_offset_s).validate())
    assert moved == 40
    new_ns = int(round(new_offset_s * 1e9))
    assert state.newest_ns == int(t_ns[39]) + new_ns
    for i in range(40, 80):  # the samples still to come keep their own stamps
        assert state.add(int(t_ns[i]), tuple(p[i]), tuple(q[i]), 'world', None).accepted
    assert state.drops[DROP_OUT_OF_ORDER] == 0
    reference = filled(replace(config, time_offset_s=new_offset_s), t_ns, p, q)
    t_eval = np.linspace(int(t_ns[1]), int(t_ns[-2]), 300).astype(np.int64) + new_ns
    close_poses(state.query(t_eval), reference.query(t_eval), 1e-12)
    # the same offset again moves nothing
    assert state.reconfigure(state.config) == 0


def test_the_offset_is_a_bounded_double_naming_the_parameter():
    from pose_interp.config import MAX_TIME_OFFSET_S
    with pytest.raises(ConfigError, match=r'a\.time_offset_s must be <= '):
        SourceConfig(name='a', topic='/a', time_offset_s=2 * MAX_TIME_OFFSET_S).validate()
    with pytest.raises(ConfigError, match=r'a\.time_offset_s must be finite'):
        SourceConfig(name='a', topic='/a', time_offset_s=float('nan')).validate()
    # a boot clock against the epoch is within the bound
    assert SourceConfig(name='a', topic='/a', time_offset_s=-1.7e9).validate()


def test_a_stamp_the_offset_takes_past_a_ros_time_is_dropped_and_named():
    t_ns, p, q = helix_samples(10)   # epoch stamps: + 1e9 s is past int32 seconds
    config = SourceConfig(name='a', topic='/a', time_offset_s=1.0e9).validate()
    state = SourceState(config)
    result = state.add(int(t_ns[0]), tuple(p[0]), tuple(q[0]), 'world', None)
    assert not result.accepted and result.reason == DROP_STAMP_OUT_OF_RANGE
    assert 'a.time_offset_s=1000000000.0' in result.detail and 'ROS Time' in result.detail
    assert state.drops[DROP_STAMP_OUT_OF_RANGE] == 1 and len(state) == 0
    # the samples held cannot be moved there either: the change is refused before it applies
    state = filled(SourceConfig(name='a', topic='/a').validate(), t_ns, p, q)
    assert state.time_offset_problem(OFFSET_NS) == ''
    problem = state.time_offset_problem(10**18)
    assert problem.startswith('a.time_offset_s=1000000000.0 would move the held samples')
    assert str(int(t_ns[-1]) + 10**18) in problem
    assert int(t_ns[-1]) + 10**18 > MAX_STAMP_NS


# ---------------------------------------------------------------------------------------------
# The node

rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Header  # noqa: E402
from test_node import one_source  # noqa: E402

from pose_interp.ros import conversions as conv  # noqa: E402
from pose_interp.ros.client import PoseInterpClient, call, wait_for  # noqa: E402

from helpers import (  # noqa: E402
    client_node,
    start_node_process,
    stop_process,
    wait_until_held,
)

SPIN_TIMEOUT_S = 20.0


def test_get_pose_outputs_and_triggers_use_the_shifted_clock(make_harness):
    params = one_source(time_offset_s=OFFSET_S)
    params.update({'outputs': ['out'], 'out.source': 'a', 'out.rate_hz': 50.0,
                   'out.delay_s': 0.25, 'triggers': ['cam'], 'cam.source': 'a',
                   'cam.topic': '/test/cam', 'cam.type': 'Header', 'cam.qos': 'reliable'})
    h = make_harness(params)
    got = {'out': [], 'cam': []}
    h.driver.create_subscription(PoseStamped, '/pose_interp/out/pose', got['out'].append, 10)
    h.driver.create_subscription(PoseStamped, '/pose_interp/cam/pose', got['cam'].append, 10)
    t_ns, p, q = helix_samples(40)
    h.feed('a', '/test/a', t_ns, p, q)
    # get_pose and get_poses: a sample's pose at its stamp + offset
    p_node, _, status, _ = h.client.get_pose_arrays('a', t_ns[3:30] + OFFSET_NS)
    assert np.all(status == st.OK)
    np.testing.assert_allclose(p_node, p[3:30], rtol=0, atol=1e-9)
    packed = h.client.get_poses('a', t_ns[3:30] + OFFSET_NS)
    np.testing.assert_allclose(packed.p, p_node, rtol=0, atol=1e-12)
    assert h.client.get_poses('a', [int(t_ns[0])]).status[0] == st.OUT_OF_RANGE
    # the rate output: delay_s behind the newest sample on the node's clock
    expected = int(t_ns[-1]) + OFFSET_NS - NS_PER_S // 4
    wait_for(h.executor, lambda: got['out']
             and conv.stamp_to_ns(got['out'][-1].header.stamp) == expected, SPIN_TIMEOUT_S,
             lambda: f'rate output at {expected}, got {[m.header.stamp for m in got["out"]]}')
    # a trigger stamped on the node's clock gets the pose of the sample it names
    cam = h.publisher('/test/cam', Header, depth=10)
    cam.publish(Header(stamp=conv.ns_to_stamp(int(t_ns[20]) + OFFSET_NS), frame_id='cam'))
    wait_for(h.executor, lambda: got['cam'], SPIN_TIMEOUT_S, 'the trigger pose')
    pos = got['cam'][0].pose.position
    np.testing.assert_allclose([pos.x, pos.y, pos.z], p[20], rtol=0, atol=1e-9)


def test_a_source_on_a_late_clock_corrected_gives_the_poses_of_the_true_one(make_harness,
                                                                            shared_data):
    from pose_interp.io.trajectory_files import read_trajectory
    traj = read_trajectory(shared_data / 'euroc_v102' / 'V102_groundtruth.csv')
    keep = slice(0, 4000, 20)  # 20 s of the 200 Hz ground truth at 10 Hz
    t_s, p_s, q_s = traj.t_ns[keep], traj.p_xyz[keep], traj.q_xyzw[keep]
    params = {'sources': ['ref', 'late'], 'diagnostics_rate_hz': 0.0,
              'ref.topic': '/test/ref', 'ref.window_s': 60.0,
              'late.topic': '/test/late', 'late.window_s': 60.0,
              'late.time_offset_s': OFFSET_S}
    h = make_harness(params)
    # the same motion, stamped by a clock OFFSET_S behind the node's
    h.feed('ref', '/test/ref', t_s, p_s, q_s)
    h.feed('late', '/test/late', t_s - OFFSET_NS, p_s, q_s)
    t_eval = traj.t_ns[(traj.t_ns > t_s[0]) & (traj.t_ns < t_s[-1])]
    ref = h.client.get_poses('ref', t_eval, with_twist=True)
    late = h.client.get_poses('late', t_eval, with_twist=True)
    assert np.all(ref.status == st.OK) and np.all(late.status == st.OK)
    for a, b in ((late.p, ref.p), (late.q, ref.q), (late.v, ref.v), (late.w, ref.w)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    # uncorrected (the offset set back to 0), the late source is off by the offset's motion
    result = h.node.set_parameters([Parameter('late.time_offset_s', value=0.0)])[0]
    assert result.successful, result.reason
    late = h.client.get_poses('late', t_eval[t_eval < t_s[-1] - OFFSET_NS])
    ref = h.client.get_poses('ref', t_eval[t_eval < t_s[-1] - OFFSET_NS])
    assert np.max(np.linalg.norm(late.p - ref.p, axis=1)) > 0.05


def test_a_runtime_change_moves_the_held_samples(make_harness):
    h = make_harness(one_source(time_offset_s=OFFSET_S))
    t_ns, p, q = helix_samples(60)
    h.feed('a', '/test/a', t_ns[:30], p[:30], q[:30])
    # an integer is refused by rclpy's own type check (its reason names the types only)
    refused = h.node.set_parameters([Parameter('a.time_offset_s', value=1)])[0]
    assert not refused.successful and 'DOUBLE' in refused.reason
    # past the bound or not finite: refused by the descriptor's range, naming the parameter
    for bad in (3.0e9, -3.0e9, float('nan'), float('inf')):
        refused = h.node.set_parameters([Parameter('a.time_offset_s', value=bad)])[0]
        assert not refused.successful, bad
        assert 'a.time_offset_s out of range' in refused.reason, refused.reason
        assert f'value: {bad}' in refused.reason, refused.reason
    # within the bound, but the held epoch samples would leave a ROS Time: refused, named
    refused = h.node.set_parameters([Parameter('a.time_offset_s', value=1.0e9)])[0]
    assert not refused.successful
    assert 'a.time_offset_s=1000000000.0 would move the held samples' in refused.reason
    # nothing moved on a refusal
    assert h.node.sources['a'].newest_ns == int(t_ns[29]) + OFFSET_NS
    new_ns = -125_000_000
    result = h.node.set_parameters([Parameter('a.time_offset_s', value=new_ns * 1e-9)])[0]
    assert result.successful, result.reason
    assert h.node.sources['a'].config.time_offset_ns == new_ns
    assert h.node.config.source('a').time_offset_s == -0.125
    h.feed('a', '/test/a', t_ns[30:], p[30:], q[30:])
    state = h.node.sources['a']
    assert state.drops[DROP_OUT_OF_ORDER] == 0 and len(state) == 60
    p_node, _, status, _ = h.client.get_pose_arrays('a', t_ns[2:58] + new_ns)
    assert np.all(status == st.OK)
    np.testing.assert_allclose(p_node, p[2:58], rtol=0, atol=1e-9)


def test_a_rate_output_never_goes_back_when_the_offset_decreases(make_harness):
    params = one_source(time_offset_s=OFFSET_S)
    params.update({'outputs': ['out'], 'out.source': 'a', 'out.rate_hz': 100.0,
                   'out.delay_s': 0.1})
    h = make_harness(params)
    got = []
    h.driver.create_subscription(PoseStamped, '/pose_interp/out/pose', got.append, 100)
    t_ns, p, q = helix_samples(40)
    h.feed('a', '/test/a', t_ns, p, q)
    first = int(t_ns[-1]) + OFFSET_NS - NS_PER_S // 10
    wait_for(h.executor, lambda: got and conv.stamp_to_ns(got[-1].header.stamp) == first,
             SPIN_TIMEOUT_S, 'the rate output at the newest shifted sample')
    out = h.node.outputs.items[0]
    skipped = out.skipped['no_new_sample']
    assert h.node.set_parameters([Parameter('a.time_offset_s', value=0.0)])[0].successful
    wait_for(h.executor, lambda: out.skipped['no_new_sample'] > skipped + 5, SPIN_TIMEOUT_S,
             'the output skipping')
    stamps = [conv.stamp_to_ns(m.header.stamp) for m in got]
    assert stamps == sorted(set(stamps)) and stamps[-1] == first
    # samples past the last published stamp (on the new clock) publish again
    t_more = int(t_ns[-1]) + np.arange(1, 60, dtype=np.int64) * (t_ns[1] - t_ns[0])
    more_p = np.repeat(p[-1:], len(t_more), axis=0)
    more_q = np.repeat(q[-1:], len(t_more), axis=0)
    h.feed('a', '/test/a', t_more, more_p, more_q)
    last = int(t_more[-1]) - NS_PER_S // 10
    wait_for(h.executor, lambda: conv.stamp_to_ns(got[-1].header.stamp) == last,
             SPIN_TIMEOUT_S, 'the rate output at the newest sample on the new clock')
    stamps = [conv.stamp_to_ns(m.header.stamp) for m in got]
    assert stamps == sorted(set(stamps))


def test_the_node_process_takes_the_offset_from_its_file_and_over_dds(tmp_path):
    from rcl_interfaces.srv import SetParameters
    t_ns, p, q = helix_samples(50)
    params = tmp_path / 'offset.yaml'
    params.write_text('pose_interp:\n  ros__parameters:\n    sources: [gt]\n'
                      '    diagnostics_rate_hz: 0.0\n'
                      '    gt:\n      topic: /test/offset\n      qos_depth: 1000\n'
                      f'      time_offset_s: {-OFFSET_S!r}\n')
    proc = start_node_process(params)
    try:
        with client_node('pose_interp_offset_test') as (node, executor):
            client = PoseInterpClient(node, executor)
            client.wait_for_services(START_TIMEOUT_S)
            pub = node.create_publisher(PoseStamped, '/test/offset', QoSProfile(
                depth=1000, reliability=ReliabilityPolicy.RELIABLE))
            wait_for(executor, lambda: pub.get_subscription_count() > 0, START_TIMEOUT_S,
                     'the node subscribing')
            for i in range(len(t_ns)):
                pub.publish(conv.pose_stamped(int(t_ns[i]), 'world', p[i], q[i]))
            wait_until_held(client, 'gt', int(t_ns[-1]) - OFFSET_NS, START_TIMEOUT_S)
            t_eval = np.linspace(int(t_ns[0]), int(t_ns[-1]), 400).astype(np.int64)
            packed = client.get_poses('gt', t_eval - OFFSET_NS)
            assert np.all(packed.status == st.OK), packed.response.message
            p_ref, _ = PoseSpline(t_ns, p, q, method='spline').evaluate(t_eval)
            np.testing.assert_allclose(packed.p, p_ref, rtol=0, atol=1e-9)
            # changed while it runs, as `ros2 param set` does it
            setter = node.create_client(SetParameters, '/pose_interp/set_parameters')
            wait_for(executor, setter.service_is_ready, START_TIMEOUT_S, 'set_parameters')
            request = SetParameters.Request(parameters=[
                Parameter('gt.time_offset_s', value=OFFSET_S).to_parameter_msg()])
            answer = call(executor, setter, request, START_TIMEOUT_S)
            assert answer.results[0].successful, answer.results[0].reason
            packed = client.get_poses('gt', t_eval + OFFSET_NS)
            assert np.all(packed.status == st.OK), packed.response.message
            np.testing.assert_allclose(packed.p, p_ref, rtol=0, atol=1e-9)
            assert client.get_poses('gt', [int(t_ns[0])]).status[0] == st.OUT_OF_RANGE
    finally:
        code, _, err, stopped = stop_process(proc, STOP_TIMEOUT_S)
    assert stopped and code == 0, err
    assert 'Traceback' not in err
    assert "source 'gt': moved its 50 held samples to the new time offset" in err


@pytest.mark.parametrize('value', ['.nan', '3.0e9'])
def test_the_node_process_refuses_a_bad_offset_naming_it(tmp_path, value):
    import subprocess
    params = tmp_path / 'bad_offset.yaml'
    params.write_text('pose_interp:\n  ros__parameters:\n    sources: [gt]\n'
                      f'    gt:\n      topic: /test/bad_offset\n      time_offset_s: {value}\n')
    proc = start_node_process(params)
    try:
        _, err = proc.communicate(timeout=START_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail('the node with a bad time_offset_s did not exit')
    assert proc.returncode == 1, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and 'gt.time_offset_s' in lines[0], err
    assert 'Traceback' not in err


def test_offline_interpolate_applies_the_config_offset_as_the_node_does(make_harness, tmp_path,
                                                                        shared_data):
    import subprocess

    from pose_interp.io.trajectory_files import read_trajectory, read_tum, write_tum

    from helpers import cli_exe
    traj = read_trajectory(shared_data / 'tum_rgbd_fr1xyz_fr2desk'
                           / 'freiburg1_xyz-groundtruth.txt')
    t_s, p_s, q_s = traj.t_ns[:1000:10], traj.p_xyz[:1000:10], traj.q_xyzw[:1000:10]
    source = write_tum(tmp_path / 'source.txt', t_s, p_s, q_s)
    params = tmp_path / 'offset.yaml'
    params.write_text('pose_interp:\n  ros__parameters:\n    sources: [gt]\n'
                      '    gt:\n      topic: /test/a\n      window_s: 120.0\n'
                      f'      time_offset_s: {OFFSET_S!r}\n')

    def interpolate(out, *extra):
        proc = subprocess.run([str(cli_exe()), 'interpolate', str(source), '--config',
                               str(params), '--rate', '40', '-o', str(out), *extra],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        return read_tum(out)
    offline = interpolate(tmp_path / 'config.txt')
    assert offline.t_ns[0] == int(t_s[0]) + OFFSET_NS  # on the node's clock
    # an explicit flag replaces the file's offset
    flagged = interpolate(tmp_path / 'flag.txt', '--time-offset', '0')
    assert flagged.t_ns[0] == int(t_s[0])
    # the node with the same file's values, fed the same samples over DDS
    h = make_harness(one_source(window_s=120.0, time_offset_s=OFFSET_S))
    h.feed('a', '/test/a', t_s, p_s, q_s)
    packed = h.client.get_poses('a', offline.t_ns)
    assert np.all(packed.status == st.OK), packed.response.message
    np.testing.assert_allclose(packed.p, offline.p_xyz, rtol=0, atol=1e-12)
    sign = np.sign(np.sum(packed.q * offline.q_xyzw, axis=1))[:, None]
    np.testing.assert_allclose(packed.q * sign, offline.q_xyzw, rtol=0, atol=1e-12)
