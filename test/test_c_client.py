"""
The node's get_pose from a non-Python client: the rcl C client of benchmarks/c_client.

Builds the client into a temporary folder, starts the node as a user does, feeds it samples over
DDS and lets the C client call it; the client checks every response (success, one pose and one
status per stamp) and counts the OK statuses. No timing is asserted (bench_node.py reports it).
"""

from __future__ import annotations

import os
from pathlib import Path
import shutil
import subprocess
import sys

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from pose_interp.ros import conversions as conv  # noqa: E402
from pose_interp.ros.client import PoseInterpClient, wait_for  # noqa: E402

from helpers import (  # noqa: E402
    client_node,
    helix_samples,
    start_node_process,
    stop_process,
    wait_until_held,
)

C_DIR = Path(__file__).resolve().parents[1] / 'benchmarks' / 'c_client'
PARAMS = """pose_interp:
  ros__parameters:
    sources: [bench]
    bench:
      topic: /c_client_test/pose
      window_s: 60.0
      qos_depth: 1000
"""
SAMPLES = 300
CLIENT_TIMEOUT_S = 60
STOP_TIMEOUT_S = 5.0


@pytest.fixture(scope='module')
def c_client(tmp_path_factory) -> Path:
    compiler = os.environ.get('CC', 'gcc')
    if shutil.which(compiler) is None:
        pytest.skip(f'no C compiler ({compiler!r} not found) to build benchmarks/c_client')
    out = tmp_path_factory.mktemp('c_client') / 'get_pose_client'
    run = subprocess.run(['bash', str(C_DIR / 'build.sh'), sys.prefix, str(out)],
                         capture_output=True, text=True, timeout=120)
    if 'shared libpython not found' in run.stderr:  # e.g. a fallback Python built static
        pytest.skip(f'the C client cannot be linked here: {run.stderr.strip()}')
    assert run.returncode == 0, f'build.sh failed: {run.stderr}'
    return out


def test_the_c_client_gets_every_pose_from_the_node(c_client, tmp_path):
    params = tmp_path / 'params.yaml'
    params.write_text(PARAMS)
    node_proc = start_node_process(params)
    try:
        with client_node('c_client_test_feeder') as (node, executor):
            client = PoseInterpClient(node, executor)
            client.wait_for_services(20.0)
            pub = node.create_publisher(PoseStamped, '/c_client_test/pose', QoSProfile(
                depth=SAMPLES, reliability=ReliabilityPolicy.RELIABLE))
            wait_for(executor, lambda: pub.get_subscription_count() > 0, 20.0, 'subscription')
            t, p, q = helix_samples(SAMPLES)
            for i in range(SAMPLES):
                pub.publish(conv.pose_stamped(int(t[i]), 'world', p[i], q[i]))
            wait_until_held(client, 'bench', int(t[-1]), 20.0)
            runs = {}
            for stamps, calls in ((1, 50), (1000, 5)):
                cmd = ['timeout', '-k', '5', str(CLIENT_TIMEOUT_S), str(c_client),
                       '/pose_interp/get_pose', 'bench', str(int(t[0])), str(int(t[-1])),
                       str(stamps), '2', str(calls)]
                runs[stamps] = subprocess.run(cmd, capture_output=True, text=True)
            # a source the node does not have: the client sees success=false and says so
            unknown = subprocess.run(
                ['timeout', '-k', '5', str(CLIENT_TIMEOUT_S), str(c_client),
                 '/pose_interp/get_pose', 'nope', '0', '10', '1', '0', '1'],
                capture_output=True, text=True)
    finally:
        code, _, err, stopped = stop_process(node_proc, STOP_TIMEOUT_S)
    assert stopped and code == 0, err
    for stamps, run in runs.items():
        assert run.returncode == 0, run.stderr
        fields = dict(kv.split('=') for kv in run.stdout.split())
        assert int(fields['stamps']) == stamps
        # every stamp lies inside the samples: every status is OK
        assert int(fields['ok_statuses']) == int(fields['calls']) * stamps, run.stdout
        assert np.isfinite(float(fields['p50_ms']))
    assert unknown.returncode == 4, unknown.stderr
    assert "unknown source 'nope'" in unknown.stderr
