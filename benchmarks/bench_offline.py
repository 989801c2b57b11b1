"""
Offline tool speed, beside its anchors measured in the same run.

1. ``pose-interp interpolate`` end to end (process start, parsing, spline, writing) on the 200 Hz
   EuRoC V1_02 ground truth at N stamps (default 1e6) from an ``--at`` file, beside a plain
   numpy + scipy script doing the same job (``loadtxt``, ``CubicSpline`` + ``RotationSpline``,
   ``savetxt``). Target: >= 50k poses/s for ours. Wall and CPU seconds of each child process.
2. Reading poses from bags with ``pose_interp.io.bags.read_bag_poses`` beside rosbags' own
   ``AnyReader`` loop (messages, deserialise, pull the seven numbers): target >= 0.5x.

Run: ``.venv/bin/python benchmarks/bench_offline.py [--stamps N] [--repeat R]``. The machine is
shared: wall time depends on load, CPU time less so; both are printed.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pose_interp.io import bags  # noqa: E402
from pose_interp.io.stamps import read_stamps_file, seconds_text_from_ns  # noqa: E402
from pose_interp.io.trajectory_files import read_trajectory, read_tum, write_tum  # noqa: E402

TARGET_POSES_PER_S = 50_000
TARGET_BAG_RATIO = 0.5
EUROC = 'euroc_v102/V102_groundtruth.csv'
BAG_CASES = [
    ('evo_ros_example_bag/derived/ROS_example_mcap', 'groundtruth', None, None),
    ('evo_ros_example_bag/ROS_example.bag', 'groundtruth', None, None),
    ('nav2_turtlebot_sim_mcap/nav2_turtlebot.mcap', '/odom', None, None),
    ('nav2_turtlebot_sim_mcap/nav2_turtlebot.mcap', '/tf', 'odom', 'base_link'),
    ('evo_tf_bag/tf_example', '/tf', 'odom', 'base_footprint'),
]

BASELINE_SCRIPT = """\
import sys
import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

csv, at_file, out = sys.argv[1:4]
gt = np.loadtxt(csv, delimiter=',', comments='#', usecols=range(8))
at = np.loadtxt(at_file)
t0 = gt[0, 0]
ts = (gt[:, 0] - t0) / 1e9
te = at - t0 / 1e9
p = CubicSpline(ts, gt[:, 1:4])(te)
q = RotationSpline(ts, Rotation.from_quat(gt[:, [5, 6, 7, 4]]))(te).as_quat()
np.savetxt(out, np.column_stack([at, p, q]), fmt='%.9f')
"""


def data_root() -> Path:
    return Path(os.environ.get('POSE_INTERP_DATA', REPO.parent / 'shared' / 'data'))


def script_path() -> Path:
    for folder in (Path(sys.executable).parent, REPO / '.venv' / 'bin'):
        if (folder / 'pose-interp').is_file():
            return folder / 'pose-interp'
    raise SystemExit('pose-interp is not installed (make .venv)')


def timed_child(cmd: list[str]) -> tuple[float, float]:
    """Wall and CPU (user + sys) seconds of one child process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode not in (0, 1):
        raise SystemExit(f'{cmd[0]} failed ({proc.returncode}): {proc.stderr.strip()}')
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def bench_interpolate(root: Path, n: int, repeat: int, work: Path) -> None:
    gt = read_trajectory(root / EUROC)
    rng = np.random.default_rng(20261212)
    t = np.unique(rng.integers(int(gt.t_ns[0]), int(gt.t_ns[-1]), n))
    n = t.shape[0]
    at = work / 'at.txt'
    at.write_text('\n'.join(seconds_text_from_ns(v) for v in t.tolist()) + '\n')
    baseline = work / 'baseline.py'
    baseline.write_text(BASELINE_SCRIPT)
    ours_out = work / 'ours.txt'
    base_out = work / 'base.txt'
    rows = {'pose-interp interpolate': [], 'numpy+scipy script': []}
    for _ in range(repeat):
        rows['pose-interp interpolate'].append(timed_child(
            [str(script_path()), 'interpolate', str(root / EUROC), '--at', str(at), '-o',
             str(ours_out), '--force']))
        rows['numpy+scipy script'].append(timed_child(
            [sys.executable, str(baseline), str(root / EUROC), str(at), str(base_out)]))
    print(f'\n## interpolate: {n} stamps against {len(gt)} poses (EuRoC V1_02, 200 Hz), '
          f'best of {repeat}')
    print(f'{"":<26}{"wall s":>8}{"cpu s":>8}{"poses/s wall":>14}{"poses/s cpu":>13}')
    for name, runs in rows.items():
        wall = min(r[0] for r in runs)
        cpu = min(r[1] for r in runs)
        print(f'{name:<26}{wall:>8.2f}{cpu:>8.2f}{n / wall:>14,.0f}{n / cpu:>13,.0f}')
    ours = read_tum(ours_out)
    base = np.loadtxt(base_out)
    assert len(ours) == n and np.array_equal(ours.t_ns, t)
    base_t_err_ns = np.abs(np.round(base[:, 0] * 1e9) - t.astype(np.float64)).max()
    dp = np.abs(ours.p_xyz - base[:, 1:4]).max()
    print(f'ours vs baseline: max |dp| {dp * 1e3:.4f} mm (different cubic splines); baseline '
          f'stamps off by up to {base_t_err_ns:.0f} ns (float seconds), ours exact')
    wall = min(r[0] for r in rows['pose-interp interpolate'])
    verdict = 'meets' if n / wall >= TARGET_POSES_PER_S else 'MISSES'
    print(f'target >= {TARGET_POSES_PER_S:,} poses/s end to end (wall): {verdict}')
    # Where our time goes, in process.
    stages = {}
    start = time.perf_counter()
    t_read = read_stamps_file(at)
    stages['parse --at'] = time.perf_counter() - start
    start = time.perf_counter()
    traj = read_trajectory(root / EUROC)
    stages['read CSV'] = time.perf_counter() - start
    from pose_interp.core.spline import PoseSpline
    start = time.perf_counter()
    p, q = PoseSpline(traj.t_ns, traj.p_xyz, traj.q_xyzw).evaluate(t_read)
    stages['spline build + evaluate'] = time.perf_counter() - start
    start = time.perf_counter()
    write_tum(work / 'stage.txt', t_read, p, q, force=True)
    stages['write TUM'] = time.perf_counter() - start
    print('in-process stages (wall s): ' + ', '.join(f'{k} {v:.2f}' for k, v in stages.items()))


def rosbags_read(path: Path, topic: str, parent: str | None, child: str | None) -> int:
    """The anchor: rosbags' AnyReader loop pulling stamps and the seven pose numbers."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    rows = []
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        cons = [c for c in reader.connections if c.topic == topic]
        for con, _, raw in reader.messages(connections=cons):
            msg = reader.deserialize(raw, con.msgtype)
            if parent is not None:
                for tf in msg.transforms:
                    if tf.header.frame_id == parent and tf.child_frame_id == child:
                        tr, ro = tf.transform.translation, tf.transform.rotation
                        rows.append((tf.header.stamp.sec, tf.header.stamp.nanosec, tr.x, tr.y,
                                     tr.z, ro.x, ro.y, ro.z, ro.w))
                continue
            pose = msg.pose.pose if hasattr(msg.pose, 'pose') else msg.pose
            pp, qq = pose.position, pose.orientation
            rows.append((msg.header.stamp.sec, msg.header.stamp.nanosec, pp.x, pp.y, pp.z,
                         qq.x, qq.y, qq.z, qq.w))
    return len(rows)


def bench_bags(root: Path, repeat: int) -> None:
    print(f'\n## bag read: poses of one source, best of {repeat}')
    print(f'{"bag":<44}{"topic":<22}{"msgs":>7}{"ours msg/s":>12}{"rosbags msg/s":>15}'
          f'{"ratio":>7}')
    worst = None
    for name, topic, parent, child in BAG_CASES:
        path = root / name
        ours_s, theirs_s = [], []
        count = 0
        for _ in range(repeat):
            start = time.perf_counter()
            count = len(bags.read_bag_poses(path, topic, parent=parent, child=child))
            ours_s.append(time.perf_counter() - start)
            start = time.perf_counter()
            assert rosbags_read(path, topic, parent, child) == count
            theirs_s.append(time.perf_counter() - start)
        ours, theirs = count / min(ours_s), count / min(theirs_s)
        ratio = ours / theirs
        worst = ratio if worst is None else min(worst, ratio)
        label = topic + (f' {parent}->{child}' if parent else '')
        print(f'{Path(name).name:<44}{label:<22}{count:>7}{ours:>12,.0f}{theirs:>15,.0f}'
              f'{ratio:>7.2f}')
    verdict = 'meets' if worst >= TARGET_BAG_RATIO else 'MISSES'
    print(f'target >= {TARGET_BAG_RATIO}x rosbags: worst {worst:.2f}x, {verdict}')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--stamps', type=int, default=1_000_000)
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--skip-interpolate', action='store_true')
    args = parser.parse_args()
    root = data_root()
    if not root.is_dir():
        raise SystemExit(f'shared recordings not found at {root} (set POSE_INTERP_DATA)')
    print(f'# bench_offline: python {sys.version.split()[0]}, numpy {np.__version__}, '
          f'load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores')
    with tempfile.TemporaryDirectory(prefix='bench_offline_') as tmp:
        if not args.skip_interpolate:
            bench_interpolate(root, args.stamps, args.repeat, Path(tmp))
    bench_bags(root, args.repeat)


if __name__ == '__main__':
    main()
