"""
A message's covariance reaches the node's store.

PoseWithCovarianceStamped and Odometry over real DDS, taken as bytes by the node's raw
subscriptions (ros/cdr.py), judged and counted; PoseStamped carries none.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip('rclpy', reason='rclpy is not installed (run make setup)')

from pose_interp.core.samples import COVARIANCE_INVALID, COVARIANCE_UNKNOWN  # noqa: E402
from pose_interp.ros import conversions as conv  # noqa: E402
from pose_interp.ros.client import wait_for  # noqa: E402

from helpers import helix_samples  # noqa: E402

N = 30
SPIN_TIMEOUT_S = 20.0
# samples whose covariance is not usable: all zeros (ROS "unknown"), and not PSD
UNKNOWN_AT = 4
INVALID_AT = 11


def covariances(rng, n):
    a = rng.normal(size=(n, 6, 6))
    return a @ np.swapaxes(a, 1, 2) * 1e-4 + np.eye(6) * 1e-6


def test_message_covariances_reach_the_store(make_harness, rng):
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    params = {'sources': ['amcl', 'odom', 'plain'], 'diagnostics_rate_hz': 0.0,
              'amcl.topic': '/test/cov/amcl', 'amcl.type': 'PoseWithCovarianceStamped',
              'amcl.method': 'linear',
              'odom.topic': '/test/cov/odom', 'odom.type': 'Odometry', 'odom.method': 'spline',
              'plain.topic': '/test/cov/plain'}
    h = make_harness(params)
    t, p, q = helix_samples(N)
    c = covariances(rng, N)
    bad = c.copy()
    bad[UNKNOWN_AT] = 0.0
    bad[INVALID_AT, 5, 5] = -1.0
    amcl_pub = h.publisher('/test/cov/amcl', PoseWithCovarianceStamped)
    odom_pub = h.publisher('/test/cov/odom', Odometry)
    plain_pub = h.publisher('/test/cov/plain', conv.MESSAGE_TYPES['PoseStamped'][0])
    for i in range(N):
        amcl = PoseWithCovarianceStamped()
        amcl.header.stamp = conv.ns_to_stamp(int(t[i]))
        amcl.header.frame_id = 'map'
        conv.fill_pose(amcl.pose.pose, p[i], q[i])
        amcl.pose.covariance = bad[i].reshape(36).tolist()
        amcl_pub.publish(amcl)
        odom = Odometry(child_frame_id='base_link')
        odom.header.stamp = conv.ns_to_stamp(int(t[i]))
        odom.header.frame_id = 'odom'
        conv.fill_pose(odom.pose.pose, p[i], q[i])
        odom.pose.covariance = c[i].reshape(36).tolist()
        odom.twist.covariance = [7.0] * 36  # must not be read as the pose's
        odom_pub.publish(odom)
        plain = conv.MESSAGE_TYPES['PoseStamped'][0]()
        plain.header.stamp = conv.ns_to_stamp(int(t[i]))
        plain.header.frame_id = 'world'
        conv.fill_pose(plain.pose, p[i], q[i])
        plain_pub.publish(plain)
    sources = h.node.sources
    for name in ('amcl', 'odom', 'plain'):
        wait_for(h.executor, lambda s=sources[name]: len(s) >= N, SPIN_TIMEOUT_S, name)
    amcl = sources['amcl']
    assert dict(amcl.covariance_refused) == {COVARIANCE_UNKNOWN: 1, COVARIANCE_INVALID: 1}
    assert sum(amcl.drops.values()) == 0 and len(amcl) == N
    held = amcl.covariances()
    good = [i for i in range(N) if i not in (UNKNOWN_AT, INVALID_AT)]
    np.testing.assert_allclose(held[good], c[good], atol=1e-15)
    assert np.all(np.isnan(held[[UNKNOWN_AT, INVALID_AT]]))
    odom = sources['odom']
    assert not odom.covariance_refused
    np.testing.assert_allclose(odom.covariances(), c, atol=1e-15)
    result = odom.query(t, with_covariance=True)
    np.testing.assert_allclose(result.cov, c, atol=1e-12)
    assert not sources['plain'].has_covariance
    assert np.all(np.isnan(sources['plain'].query(t[:3], with_covariance=True).cov))
    # the node's diagnostics report the counts beside the drops
    status = h.node.diagnostics._source_status('amcl', amcl, 1.0,
                                               h.node.get_clock().now().nanoseconds)
    values = {kv.key: kv.value for kv in status.values}
    assert values[COVARIANCE_UNKNOWN] == '1' and values[COVARIANCE_INVALID] == '1'
    assert values['drops_frame_mismatch'] == '0'
