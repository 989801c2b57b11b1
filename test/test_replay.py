"""
Rosbag replay: real bags played into the running node give the same poses as the offline tool.

Each case starts ``pose_interp_node`` as a user does (``--params-file`` and
``-p use_sim_time:=true``), plays a shared bag into it with ``pose-interp play --clock``, asks
``get_pose`` at held-out stamps (between samples, in gaps, outside the data), and runs
``pose-interp interpolate --status-out`` on the same bag and stamps. Where both say OK the poses
agree within 1e-9; the statuses agree at every stamp.

Every process is bounded (``timeout`` on each run, kill on the way out) and talks only on
loopback with the run's ROS_DOMAIN_ID (conftest sets both for the children).
"""

from __future__ import annotations

from pathlib import Path
import subprocess

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')


from pose_interp.core import so3  # noqa: E402
from pose_interp.core import status as st  # noqa: E402
from pose_interp.io import bags  # noqa: E402
from pose_interp.io.stamps import ns_from_seconds_text  # noqa: E402
from pose_interp.io.trajectory_files import read_tum  # noqa: E402
from pose_interp.ros.client import PoseInterpClient  # noqa: E402

from helpers import (  # noqa: E402
    cli_exe,
    client_node,
    diagnostics_by_source,
    start_node_process,
    stop_process,
    wait_until_held,
    write_stamps_file,
)

POSE_TOLERANCE = 1e-9
START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 10.0
# Bag time / wall time of the players: each case plays in about 10 to 20 s. A node process on a
# loaded machine (load average 9 to 11 on 2 cores) takes its samples more slowly than the bag
# plays them: the player then waits, after its last message, until the node has acknowledged
# everything (measured 13.7 s to more than 30 s), since what it has not is lost when the player
# exits. Generous bounds: they cost nothing when the node keeps up.
ACK_TIMEOUT_S = 180.0
PLAY_TIMEOUT_S = ACK_TIMEOUT_S + 120.0
# After the player ends, how long the node may take to have the last sample of every source
# (what it acknowledged may still wait in its subscription queue).
SETTLE_TIMEOUT_S = 120.0
# On failure: how long to wait for a /diagnostics report (the counters in the message).
DIAGNOSTICS_TIMEOUT_S = 10.0
# Subscription depth of the node in these tests: a bag plays faster than real time, and a
# reliable reader must never overwrite what it has not handled.
NODE_QOS_DEPTH = 50000
PLAYER_QOS_DEPTH = 20000
WINDOW_S = 86400.0
# Held-out stamps per source (midpoints of sample brackets and a few outside/in-gap ones).
HELD_OUT = 400


def _yaml_value(value) -> str:
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def write_params(path: Path, sources: dict[str, dict]) -> Path:
    lines = ['pose_interp:', '  ros__parameters:',
             f'    sources: [{", ".join(sources)}]']
    for name, fields in sources.items():
        lines.append(f'    {name}:')
        merged = {'window_s': WINDOW_S, 'qos_depth': NODE_QOS_DEPTH, **fields}
        for key, value in merged.items():
            lines.append(f'      {key}: {_yaml_value(value)}')
    path.write_text('\n'.join(lines) + '\n')
    return path


def held_out_stamps(t_ns: np.ndarray, rng) -> np.ndarray:
    """Stamps strictly between samples, plus some before, after and in the largest bracket."""
    mids = t_ns[:-1] + (np.diff(t_ns) * rng.uniform(0.1, 0.9, t_ns.size - 1)).astype(np.int64)
    pick = np.sort(rng.choice(mids.size, size=min(HELD_OUT, mids.size), replace=False))
    widest = int(np.argmax(np.diff(t_ns)))
    extra = [t_ns[0] - 5_000_000_000, t_ns[-1] + 5_000_000_000, t_ns[0], t_ns[-1],
             (t_ns[widest] + t_ns[widest + 1]) // 2]
    return np.unique(np.concatenate([mids[pick], np.array(extra, dtype=np.int64)]))


@pytest.fixture
def ros_client():
    with client_node('replay_test_client') as (node, executor):
        client = PoseInterpClient(node, executor)
        try:
            yield client
        finally:
            client.destroy()


def play(bag: Path, topics: list[str], rate: float,
         extra: list[str]) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        ['timeout', '-k', '5', str(PLAY_TIMEOUT_S), str(cli_exe()), 'play', str(bag), '--topics',
         *topics, '--clock', '--rate', str(rate), '--wait-subscribers', '15', '--start-delay',
         '0.5', '--qos-depth', str(PLAYER_QOS_DEPTH), '--ack-timeout', str(ACK_TIMEOUT_S),
         *extra],
        capture_output=True, text=True, timeout=PLAY_TIMEOUT_S + 10)
    assert proc.returncode == 0, proc.stderr
    assert 'published' in proc.stderr
    return proc


def offline(bag: Path, stamps: np.ndarray, tmp_path: Path, name: str, read_args: list[str]):
    at = write_stamps_file(tmp_path / f'{name}_at.txt', stamps)
    out = tmp_path / f'{name}.txt'
    status_out = tmp_path / f'{name}_status.txt'
    proc = subprocess.run(
        ['timeout', '-k', '5', '120', str(cli_exe()), 'interpolate', str(bag), *read_args, '--at',
         str(at), '-o', str(out), '--status-out', str(status_out)],
        capture_output=True, text=True, timeout=130)
    assert proc.returncode in (0, 1), proc.stderr
    rows = [line.split() for line in status_out.read_text().splitlines()[1:]]
    status = np.array([int(r[1]) for r in rows], dtype=np.uint8)
    assert [ns_from_seconds_text(r[0]) for r in rows] == stamps.tolist()
    return read_tum(out, order='keep'), status


def compare(client, source: str, stamps: np.ndarray, offline_traj, offline_status,
            tolerance_m: float = POSE_TOLERANCE, tolerance_rad: float = POSE_TOLERANCE) -> int:
    p, q, status, response = client.get_pose_arrays(source, stamps)
    assert response.success or status.size, response.message
    np.testing.assert_array_equal(
        status, offline_status,
        err_msg=f'{source}: node and offline statuses differ ({response.message})')
    ok = status == st.OK
    served = (offline_status == st.OK) | (offline_status == st.EXTRAPOLATED)
    assert offline_traj.t_ns.tolist() == stamps[served].tolist()
    p_off = np.full((stamps.size, 3), np.nan)
    q_off = np.full((stamps.size, 4), np.nan)
    p_off[served], q_off[served] = offline_traj.p_xyz, offline_traj.q_xyzw
    assert np.abs(p[ok] - p_off[ok]).max() <= tolerance_m
    angle = so3.angle_between(so3.normalize_xyzw(q[ok]), so3.normalize_xyzw(q_off[ok]))
    assert angle.max() <= tolerance_rad
    return int(ok.sum())


# The /diagnostics keys that say where samples went (docs/trust-node.md).
REPORT_KEYS = ('samples_held', 'held_back', 'lost', 'lost_method', 'lost_event', 'clears')


def failure_report(client, proc, player, end_ns: int) -> str:
    """What the node counted per source, the player's summary and the node's log, as text."""
    report = diagnostics_by_source(client, end_ns, DIAGNOSTICS_TIMEOUT_S)
    lines = []
    for name, values in report.items():
        drops = {k: v for k, v in values.items() if k.startswith('drops_') and v != '0'}
        lines.append(f'  {name}: ' + ', '.join(f'{k}={values.get(k)}' for k in REPORT_KEYS)
                     + f', drops {drops or "none"}')
    _, _, err, _ = stop_process(proc, STOP_TIMEOUT_S)
    proc.stopped_stderr = err  # the case's own stop finds the process ended
    return ('\nnode /diagnostics: ' + ('\n' + '\n'.join(lines) if lines else 'no report')
            + f'\nplayer: {player.stderr.strip()[-2000:]}'
            + f'\nnode log: {err.strip()[-4000:]}')


def run_case(shared_data, tmp_path, rng, client, bag_name, sources, topics, rate,
             extra_play=(), tolerances=(POSE_TOLERANCE, POSE_TOLERANCE)):
    """``sources``: name -> (node fields, offline read args, bag read kwargs)."""
    bag = shared_data / bag_name
    params = write_params(tmp_path / 'params.yaml', {n: s[0] for n, s in sources.items()})
    truth = {n: bags.read_bag_poses(bag, **s[2]) for n, s in sources.items()}
    proc = start_node_process(params, '-p', 'use_sim_time:=true')
    try:
        client.wait_for_services(START_TIMEOUT_S)
        player = play(bag, topics, rate, list(extra_play))
        print(player.stderr)  # how long the node took to acknowledge the bag (pytest -rP)
        end_ns = max(int(traj.t_ns[-1]) for traj in truth.values())

        def explain() -> str:
            return failure_report(client, proc, player, end_ns)
        if 'not all acknowledged' in player.stderr:
            pytest.fail('the node did not take the whole bag before the player ended'
                        + explain())
        for name, traj in truth.items():
            wait_until_held(client, name, int(traj.t_ns[-1]), SETTLE_TIMEOUT_S, explain)
        compared = {}
        for name, (_, read_args, _) in sources.items():
            stamps = held_out_stamps(truth[name].t_ns, rng)
            off_traj, off_status = offline(bag, stamps, tmp_path, name, read_args)
            compared[name] = compare(client, name, stamps, off_traj, off_status, *tolerances)
            # Each case must compare many poses, and see something that is not OK too.
            assert compared[name] >= min(HELD_OUT, truth[name].t_ns.size - 1) // 2
            assert np.any(off_status != st.OK)
        return compared
    finally:
        err = getattr(proc, 'stopped_stderr', None)
        if err is None:
            _, _, err, _ = stop_process(proc, STOP_TIMEOUT_S)
        assert 'Traceback' not in err, err


def test_replay_nav2_mcap(shared_data, tmp_path, rng, ros_client):
    sources = {
        'odom': ({'topic': '/odom', 'type': 'Odometry'}, ['--topic', '/odom'],
                 {'topic': '/odom'}),
        'amcl': ({'topic': '/amcl_pose', 'type': 'PoseWithCovarianceStamped'},
                 ['--topic', '/amcl_pose'], {'topic': '/amcl_pose'}),
        'map_odom': ({'type': 'TF', 'topic': '', 'parent_frame': 'map', 'child_frame': 'odom'},
                     ['--parent', 'map', '--child', 'odom'],
                     {'parent': 'map', 'child': 'odom'}),
    }
    run_case(shared_data, tmp_path, rng, ros_client,
             'nav2_turtlebot_sim_mcap/nav2_turtlebot.mcap', sources,
             ['/odom', '/amcl_pose', '/tf', '/tf_static'], rate=5.0)


def test_replay_three_pose_sources(shared_data, tmp_path, rng, ros_client):
    # 'ORB-SLAM' and 'S-PTAM' (ROS 1 names) are not valid ROS 2 topic names: the player
    # publishes them remapped; the offline tool reads the bag's own names.
    ros2_names = {'groundtruth': 'groundtruth', 'ORB-SLAM': 'orb_slam', 'S-PTAM': 's_ptam'}
    sources = {
        ros2: ({'topic': ros2, 'type': 'PoseStamped'}, ['--topic', name], {'topic': name})
        for name, ros2 in ros2_names.items()
    }
    run_case(shared_data, tmp_path, rng, ros_client,
             'evo_ros_example_bag/derived/ROS_example_mcap', sources, list(ros2_names),
             rate=50.0, extra_play=['--remap', 'ORB-SLAM:=orb_slam', 'S-PTAM:=s_ptam'])


def test_replay_tf_bag(shared_data, tmp_path, rng, ros_client):
    sources = {
        'base': ({'type': 'TF', 'topic': '', 'parent_frame': 'odom',
                  'child_frame': 'base_footprint'},
                 ['--parent', 'odom', '--child', 'base_footprint'],
                 {'parent': 'odom', 'child': 'base_footprint'}),
    }
    run_case(shared_data, tmp_path, rng, ros_client, 'evo_tf_bag/tf_example', sources,
             ['/tf', '/tf_static'], rate=5.0)


# gp's contract (core/methods/gp.py): the node's appends equal the offline batch within 1e-9 m
# in position; rotations are linearised once online where the batch iterates (measured 1e-5 to
# 3e-5 rad on synthetic 30 Hz data with 0.2 deg noise, test/test_methods_gp.py).
GP_TOLERANCE_M = 1e-9
GP_TOLERANCE_RAD = 1e-4


def test_replay_gp(shared_data, tmp_path, rng, ros_client):
    sources = {
        'orb_slam': ({'topic': 'orb_slam', 'type': 'PoseStamped', 'method': 'gp'},
                     ['--topic', 'ORB-SLAM', '--method', 'gp'], {'topic': 'ORB-SLAM'}),
    }
    run_case(shared_data, tmp_path, rng, ros_client,
             'evo_ros_example_bag/derived/ROS_example_mcap', sources, ['ORB-SLAM'],
             rate=10.0, extra_play=['--remap', 'ORB-SLAM:=orb_slam'],
             tolerances=(GP_TOLERANCE_M, GP_TOLERANCE_RAD))
