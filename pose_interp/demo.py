"""
The main job, end to end: a node process, sparse poses in over DDS, poses between them out.

Run: ``make demo`` or ``.venv/bin/python -m pose_interp.demo [--data FILE]``.

It starts ``pose_interp_node`` as a separate process, publishes a trajectory decimated to about
10 Hz as ``geometry_msgs/PoseStamped`` over DDS, asks ``/pose_interp/get_pose`` for the poses at
the held-out stamps between the samples, and prints how far they are from the truth, beside
tf2-style lerp+slerp computed here from the same samples. Without ``--data`` the trajectory is a
deterministic embedded one (a figure-eight with a turning, tilting orientation, 200 Hz truth);
with ``--data`` a TUM or EuRoC file (``pose_interp.io.trajectory_files.read_trajectory``).

Discovery stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless set), and
every step is bounded in time; the node is stopped with SIGINT at the end.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

from pose_interp.core import so3
from pose_interp.core import status as st
from pose_interp.core.errors import PoseInterpError
from pose_interp.core.evaluation import pose_errors
from pose_interp.io.stamps import NS_PER_S, seconds_text_from_ns

TARGET_RATE_HZ = 10.0
EMBEDDED_RATE_HZ = 200.0
EMBEDDED_DURATION_S = 20.0
EMBEDDED_T0_NS = 1_700_000_000 * NS_PER_S
# Bounds that keep the demo short on any file.
MAX_DURATION_S = 120.0
MAX_EVAL_STAMPS = 20000
EVAL_CHUNK = 2000
START_TIMEOUT_S = 30.0
DELIVERY_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 10.0
TOPIC = '/pose_interp_demo/pose'
SOURCE = 'demo'
FRAME = 'world'


def embedded_trajectory() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    The embedded truth: a figure-eight in x-y with a bobbing z, 200 Hz for 20 s.

    The orientation yaws with the direction of travel and rolls and pitches with the turn, and a
    1.3 Hz shake rides on the position (0.9 Hz on the roll), so that both position and rotation
    curve between 10 Hz samples.
    """
    n = int(EMBEDDED_DURATION_S * EMBEDDED_RATE_HZ) + 1
    t_ns = EMBEDDED_T0_NS + (np.arange(n, dtype=np.int64) * int(NS_PER_S / EMBEDDED_RATE_HZ))
    s = (t_ns - EMBEDDED_T0_NS) / NS_PER_S
    w = 2.0 * np.pi / 10.0           # one figure-eight every 10 s
    # a 1.3 Hz shake on top (a handheld or legged platform): hard for 10 Hz samples
    shake = 0.03 * np.sin(2 * np.pi * 1.3 * s)
    p = np.stack([1.5 * np.sin(w * s) + shake, 0.75 * np.sin(2 * w * s),
                  0.2 * np.sin(3 * w * s) + shake], axis=1)
    yaw = np.unwrap(np.arctan2(0.75 * 2 * w * np.cos(2 * w * s), 1.5 * w * np.cos(w * s)))
    roll = 0.3 * np.sin(2 * w * s) + 0.05 * np.sin(2 * np.pi * 0.9 * s)
    pitch = 0.2 * np.cos(3 * w * s)
    half = 0.5 * np.stack([roll, pitch, yaw], axis=1)
    cr, sr = np.cos(half[:, 0]), np.sin(half[:, 0])
    cp, sp = np.cos(half[:, 1]), np.sin(half[:, 1])
    cy, sy = np.cos(half[:, 2]), np.sin(half[:, 2])
    # q = Rz(yaw) * Ry(pitch) * Rx(roll), (x, y, z, w)
    q = np.stack([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ], axis=1)
    return t_ns, p, so3.make_continuous(q)


def decimation_step(t_ns: np.ndarray) -> int:
    """Keep every k-th sample so that the kept ones come at about 10 Hz."""
    spacing_s = float(np.median(np.diff(t_ns))) / NS_PER_S
    return max(1, int(round(1.0 / (TARGET_RATE_HZ * spacing_s))))


def lerp_slerp(t_eval, t_s, p_s, q_s):
    """tf2-style interpolation between the two samples around each stamp."""
    i = np.clip(np.searchsorted(t_s, t_eval, side='right') - 1, 0, len(t_s) - 2)
    u = (t_eval - t_s[i]) / (t_s[i + 1] - t_s[i])
    return p_s[i] + u[:, None] * (p_s[i + 1] - p_s[i]), so3.slerp(q_s[i], q_s[i + 1], u)


def _vec(v) -> str:
    return ' '.join(f'{x:+.4f}' for x in v)


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _params_yaml(window_s: float, depth: int) -> str:
    return (f'pose_interp:\n  ros__parameters:\n    sources: [{SOURCE}]\n'
            f'    diagnostics_rate_hz: 0.0\n'
            f'    {SOURCE}:\n      topic: {TOPIC}\n      method: spline\n'
            f'      window_s: {window_s:.1f}\n      qos_depth: {depth}\n')


def _stop(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def run(data: Path | None) -> int:
    """Run the demo; returns the exit code."""
    if data is not None:
        from pose_interp.io.trajectory_files import read_trajectory
        traj = read_trajectory(data)
        t_all, p_all, q_all = traj.t_ns, traj.p_xyz, traj.q_xyzw
        label = f'{data} ({traj.fmt})'
        end = t_all[0] + int(MAX_DURATION_S * NS_PER_S)
        if t_all[-1] > end:
            cut = int(np.searchsorted(t_all, end, side='right'))
            t_all, p_all, q_all = t_all[:cut], p_all[:cut], q_all[:cut]
            label += f', first {MAX_DURATION_S:.0f} s'
    else:
        t_all, p_all, q_all = embedded_trajectory()
        label = (f'embedded figure-eight ({EMBEDDED_DURATION_S:.0f} s of '
                 f'{EMBEDDED_RATE_HZ:.0f} Hz truth)')
    if len(t_all) < 4:
        raise PoseInterpError(f'{label}: only {len(t_all)} poses; the demo needs at least 4')
    step = decimation_step(t_all)
    keep = np.zeros(len(t_all), dtype=bool)
    keep[::step] = True
    t_s, p_s, q_s = t_all[keep], p_all[keep], q_all[keep]
    held = np.flatnonzero(~keep & (t_all > t_s[0]) & (t_all < t_s[-1]))
    if len(held) > MAX_EVAL_STAMPS:
        held = held[np.linspace(0, len(held) - 1, MAX_EVAL_STAMPS).astype(int)]
    if len(held) == 0:
        raise PoseInterpError(f'{label}: no stamps between the kept samples (step {step})')
    rate_hz = NS_PER_S / float(np.median(np.diff(t_s)))
    print(f'pose_interp demo: {label}')
    print(f'  {len(t_s)} of {len(t_all)} poses kept (every {step}th, ~{rate_hz:.1f} Hz), '
          f'published over DDS on {TOPIC}; {len(held)} held-out stamps asked for')

    from geometry_msgs.msg import PoseStamped
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from pose_interp.ros import conversions as conv
    from pose_interp.ros.client import PoseInterpClient, wait_for
    from pose_interp.ros.qos import publisher_profile

    window_s = (int(t_s[-1]) - int(t_s[0])) / NS_PER_S + 10.0
    depth = len(t_s) + 10
    params = Path(tempfile.mkdtemp(prefix='pose_interp_demo_')) / 'demo.yaml'
    params.write_text(_params_yaml(window_s, depth))
    node_exe = Path(sys.executable).parent / 'pose_interp_node'
    command = ([str(node_exe)] if node_exe.exists()
               else [sys.executable, '-m', 'pose_interp.ros.node'])
    proc = subprocess.Popen(command + ['--ros-args', '--params-file', str(params)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    rclpy.init()
    node = rclpy.create_node('pose_interp_demo')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    code = 0
    try:
        client = PoseInterpClient(node, executor)
        client.wait_for_services(START_TIMEOUT_S)
        pub = node.create_publisher(PoseStamped, TOPIC, publisher_profile(depth))
        wait_for(executor, lambda: pub.get_subscription_count() > 0, START_TIMEOUT_S,
                 'the node to subscribe')
        start = time.perf_counter()
        for i in range(len(t_s)):
            pub.publish(conv.pose_stamped(int(t_s[i]), FRAME, p_s[i], q_s[i]))
        deadline = time.monotonic() + DELIVERY_TIMEOUT_S
        while list(client.get_pose(SOURCE, [int(t_s[-1])]).status) != [st.OK]:
            if time.monotonic() > deadline:
                raise PoseInterpError('the node did not receive the samples in time')
            executor.spin_once(timeout_sec=0.02)
        fed_s = time.perf_counter() - start
        t_eval = t_all[held]
        chunks_p, chunks_q, chunks_s = [], [], []
        start = time.perf_counter()
        for k in range(0, len(t_eval), EVAL_CHUNK):
            p, q, status, response = client.get_pose_arrays(SOURCE, t_eval[k:k + EVAL_CHUNK])
            if not response.success:
                raise PoseInterpError(f'get_pose failed: {response.message}')
            chunks_p.append(p)
            chunks_q.append(q)
            chunks_s.append(status)
        asked_s = time.perf_counter() - start
        p_n, q_n, status = (np.concatenate(chunks_p), np.concatenate(chunks_q),
                            np.concatenate(chunks_s))
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
        node_code = _stop(proc)
        stderr = proc.stderr.read() if proc.stderr else ''
        # The node has read its parameter file by now; nothing of the run stays in /tmp.
        shutil.rmtree(params.parent, ignore_errors=True)
    if node_code != 0 or 'Traceback' in stderr:
        print(f'  the node exited with code {node_code}:\n{stderr}', file=sys.stderr)
        code = 1
    ok = status == st.OK
    counts = {st.status_name(c): int(np.count_nonzero(status == c)) for c in np.unique(status)}
    print(f'  samples delivered in {fed_s:.2f} s; {len(t_eval)} poses answered in {asked_s:.2f} s '
          f'({", ".join(f"{k}: {v}" for k, v in counts.items())})')
    if not np.any(ok):
        print('  no stamp was answered OK; nothing to compare', file=sys.stderr)
        return 1
    p_true, q_true = p_all[held][ok], q_all[held][ok]
    p_lin, q_lin = lerp_slerp(t_eval[ok], t_s, p_s, q_s)
    e_node_m, e_node_rad = pose_errors(p_n[ok], q_n[ok], p_true, q_true)
    e_lin_m, e_lin_rad = pose_errors(p_lin, q_lin, p_true, q_true)
    print()
    print(f'  error at {int(np.count_nonzero(ok))} held-out stamps     RMS mm   max mm   '
          'RMS deg   max deg')
    for name, em, er in (('node get_pose (spline)', e_node_m, e_node_rad),
                         ('lerp+slerp (tf2 style)', e_lin_m, e_lin_rad)):
        print(f'  {name:<34} {_rms(em) * 1e3:7.3f}  {np.max(em) * 1e3:7.3f}  '
              f'{np.degrees(_rms(er)):8.4f}  {np.degrees(np.max(er)):8.4f}')
    ratio_t = _rms(e_node_m) / max(_rms(e_lin_m), 1e-300)
    ratio_r = _rms(e_node_rad) / max(_rms(e_lin_rad), 1e-300)
    print(f'  {"node / lerp+slerp":<34} {ratio_t:7.3f}x          {ratio_r:8.3f}x')
    print()
    print('  a few of the answers (stamp: node position | truth | lerp+slerp, m)')
    for j in np.linspace(0, int(np.count_nonzero(ok)) - 1, 4).astype(int):
        t = int(t_eval[ok][j])
        print(f'    {seconds_text_from_ns(t)}: {_vec(p_n[ok][j])} | {_vec(p_true[j])} | '
              f'{_vec(p_lin[j])}')
    return code


def main(argv=None) -> int:
    """Command line: ``python -m pose_interp.demo [--data FILE]``."""
    parser = argparse.ArgumentParser(
        prog='python -m pose_interp.demo',
        description='Feed a trajectory at ~10 Hz to a pose_interp node over DDS and compare its '
                    'poses between the samples with the truth and with lerp+slerp.')
    parser.add_argument('--data', type=Path, default=None,
                        help='a TUM or EuRoC trajectory file (default: an embedded trajectory)')
    args = parser.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    try:
        return run(args.data)
    except (PoseInterpError, OSError) as err:  # a service timeout too: one line, no traceback
        print(f'pose_interp.demo: {err}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
