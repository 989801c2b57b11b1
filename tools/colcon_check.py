"""
The installed tree of a colcon workspace runs, as `ros2 run pose_interp pose_interp_node` would.

Run by tools/colcon_check.sh after `colcon build` and `source install/setup.bash`, inside
tools/ros_env.py (a domain of its own, discovery on this machine). It finds the package through
the ament index (as `ros2 run` does: `<prefix>/lib/pose_interp/pose_interp_node`), starts the
node with the installed `share/pose_interp/config/pose_interp.yaml`, feeds the `pose` source a
few samples, asks get_pose at a sample's stamp, and checks that the node process runs the
installed code: the C extension it maps comes from the install tree, not the checkout. Exits 1
with one line naming what failed.

usage: python tools/colcon_check.py WORKSPACE
"""

from __future__ import annotations

from pathlib import Path
import signal
import subprocess
import sys
import time

START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 10.0
N_SAMPLES = 40
RATE_HZ = 100.0


def fail(message: str) -> None:
    print(f'colcon-check: FAILED: {message}', file=sys.stderr)
    sys.exit(1)


def main() -> int:
    workspace = Path(sys.argv[1]).resolve()
    install = workspace / 'install'
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    prefix = Path(get_package_prefix('pose_interp'))
    share = Path(get_package_share_directory('pose_interp'))
    if install not in prefix.parents:
        fail(f'the ament index finds pose_interp at {prefix}, not under {install}')
    exe = prefix / 'lib' / 'pose_interp' / 'pose_interp_node'
    params = share / 'config' / 'pose_interp.yaml'
    for path in (exe, params):
        if not path.is_file():
            fail(f'{path} is not installed')
    import pose_interp
    if install not in Path(pose_interp.__file__).resolve().parents:
        fail(f'python imports pose_interp from {pose_interp.__file__}, not the install tree')
    ext = sorted((prefix / 'lib').glob('python3*/site-packages/pose_interp/core/_ext/_spline*.so'))
    if not ext:
        fail(f'the C extension is not installed under {prefix / "lib"}')

    from geometry_msgs.msg import PoseStamped
    import numpy as np
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from pose_interp.core import status as st
    from pose_interp.ros import conversions as conv
    from pose_interp.ros.client import PoseInterpClient, wait_for

    proc = subprocess.Popen([str(exe), '--ros-args', '--params-file', str(params)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rclpy.init()
    node = rclpy.create_node('pose_interp_colcon_check')
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    try:
        client = PoseInterpClient(node, executor)
        client.wait_for_services(START_TIMEOUT_S)
        pub = node.create_publisher(PoseStamped, '/pose', QoSProfile(
            depth=N_SAMPLES, reliability=ReliabilityPolicy.RELIABLE))
        wait_for(executor, lambda: pub.get_subscription_count() > 0, START_TIMEOUT_S,
                 'the node subscribing to /pose')
        t0_ns = 1_700_000_000 * 10**9
        t_ns = t0_ns + (np.arange(N_SAMPLES) * (1e9 / RATE_HZ)).astype(np.int64)
        for k, t in enumerate(t_ns):
            pub.publish(conv.pose_stamped(int(t), 'world', (0.01 * k, 0.0, 0.0),
                                          (0.0, 0.0, 0.0, 1.0)))
        at = int(t_ns[N_SAMPLES // 2])
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            response = client.get_pose('pose', [at])
            if response.success and list(response.status) == [st.OK]:
                break
            if time.monotonic() > deadline:
                fail(f'get_pose at a sample stamp: {list(response.status)} {response.message}')
            executor.spin_once(timeout_sec=0.1)
        x = response.poses[0].pose.position.x
        if abs(x - 0.01 * (N_SAMPLES // 2)) > 1e-9:
            fail(f'get_pose at sample {N_SAMPLES // 2} gave x = {x!r}')
        maps = Path(f'/proc/{proc.pid}/maps').read_text()
        mapped = {line.split()[-1] for line in maps.splitlines() if '_spline' in line}
        if not mapped or not all(install in Path(m).parents for m in mapped):
            fail(f'the node maps the C extension from {sorted(mapped) or "nowhere"}, '
                 f'not from {install}')
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        node.destroy_node()
        rclpy.try_shutdown()
    if proc.returncode != 0 or 'Traceback' in err:
        fail(f'the node exited {proc.returncode}:\n{err}')
    print(f'colcon-check: ok: {exe} (ament index) served get_pose from {params}; '
          f'C extension {sorted(mapped)[0]}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
