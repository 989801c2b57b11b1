"""
Messages to plain numbers and back, with stamps as integer nanoseconds.

Readers take a message and return ``(t_ns, p, q, frame_id, child_frame_id)`` with ``p`` and
``q`` as tuples of floats (x, y, z) and (x, y, z, w): the node's per-sample path stays free of
numpy allocations. Writers build messages from arrays.
"""

from __future__ import annotations

from typing import Callable

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseStamped, PoseWithCovarianceStamped, TransformStamped
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np

NS_PER_S = 1_000_000_000

Sample = tuple[int, tuple[float, float, float], tuple[float, float, float, float], str,
               'str | None']


def stamp_to_ns(stamp) -> int:
    """``builtin_interfaces/Time`` to int nanoseconds."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def ns_to_stamp(t_ns: int) -> Time:
    """Int nanoseconds to ``builtin_interfaces/Time`` (``nanosec`` in [0, 1e9))."""
    sec, nanosec = divmod(int(t_ns), NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


def stamps_to_ns(stamps) -> np.ndarray:
    """A sequence of ``builtin_interfaces/Time`` to an int64 array (ns)."""
    return np.fromiter((s.sec * NS_PER_S + s.nanosec for s in stamps), dtype=np.int64,
                       count=len(stamps))


def _pose_tuple(pose):
    pos = pose.position
    ori = pose.orientation
    return (pos.x, pos.y, pos.z), (ori.x, ori.y, ori.z, ori.w)


def read_pose_stamped(msg: PoseStamped) -> Sample:
    """PoseStamped: no child frame."""
    p, q = _pose_tuple(msg.pose)
    return stamp_to_ns(msg.header.stamp), p, q, msg.header.frame_id, None


def read_pose_with_covariance_stamped(msg: PoseWithCovarianceStamped) -> Sample:
    """PoseWithCovarianceStamped: no child frame; the covariance is not used."""
    p, q = _pose_tuple(msg.pose.pose)
    return stamp_to_ns(msg.header.stamp), p, q, msg.header.frame_id, None


def read_odometry(msg: Odometry) -> Sample:
    """Odometry: the pose part, with ``child_frame_id``."""
    p, q = _pose_tuple(msg.pose.pose)
    return stamp_to_ns(msg.header.stamp), p, q, msg.header.frame_id, msg.child_frame_id


def read_transform_stamped(msg: TransformStamped) -> Sample:
    """TransformStamped: translation and rotation, with ``child_frame_id``."""
    tr = msg.transform.translation
    ro = msg.transform.rotation
    return (stamp_to_ns(msg.header.stamp), (tr.x, tr.y, tr.z), (ro.x, ro.y, ro.z, ro.w),
            msg.header.frame_id, msg.child_frame_id)


MESSAGE_TYPES: dict[str, tuple[type, Callable]] = {
    'PoseStamped': (PoseStamped, read_pose_stamped),
    'PoseWithCovarianceStamped': (PoseWithCovarianceStamped, read_pose_with_covariance_stamped),
    'Odometry': (Odometry, read_odometry),
    'TransformStamped': (TransformStamped, read_transform_stamped),
}


def strip_frame(frame: str) -> str:
    """Frame id without a leading ``/`` (tf2 ignores it, and so do we)."""
    return frame[1:] if frame.startswith('/') else frame


def fill_pose(pose: Pose, p, q) -> Pose:
    """Write position ``p`` (3,) and orientation ``q`` (4,) into ``pose``; returns it."""
    pos = pose.position
    pos.x, pos.y, pos.z = float(p[0]), float(p[1]), float(p[2])
    ori = pose.orientation
    ori.x, ori.y, ori.z, ori.w = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    return pose


def pose_stamped(t_ns: int, frame_id: str, p, q) -> PoseStamped:
    """A PoseStamped at ``t_ns``."""
    msg = PoseStamped()
    msg.header.stamp = ns_to_stamp(t_ns)
    msg.header.frame_id = frame_id
    fill_pose(msg.pose, p, q)
    return msg


def poses_stamped(t_ns: np.ndarray, frame_id: str, p: np.ndarray, q: np.ndarray,
                  stamps=None) -> list[PoseStamped]:
    """
    PoseStamped messages for many stamps.

    Parameters
    ----------
    t_ns : numpy.ndarray of int64, shape (M,)
    frame_id : str
    p, q : numpy.ndarray, shapes (M, 3), (M, 4)
    stamps : sequence of Time, optional
        The request's own stamps, reused as they are (saves rebuilding them).
    """
    out = []
    rows = np.concatenate([p, q], axis=1).tolist()
    for i, row in enumerate(rows):
        msg = PoseStamped()
        header = msg.header
        header.stamp = stamps[i] if stamps is not None else ns_to_stamp(int(t_ns[i]))
        header.frame_id = frame_id
        pose = msg.pose
        pos = pose.position
        pos.x, pos.y, pos.z = row[0], row[1], row[2]
        ori = pose.orientation
        ori.x, ori.y, ori.z, ori.w = row[3], row[4], row[5], row[6]
        out.append(msg)
    return out


def twist(v, w) -> Twist:
    """A Twist from linear ``v`` (3,) and angular ``w`` (3,)."""
    msg = Twist()
    msg.linear.x, msg.linear.y, msg.linear.z = float(v[0]), float(v[1]), float(v[2])
    msg.angular.x, msg.angular.y, msg.angular.z = float(w[0]), float(w[1]), float(w[2])
    return msg


def twists(v: np.ndarray, w: np.ndarray) -> list[Twist]:
    """Twist messages, one per row of ``v`` and ``w`` (M, 3)."""
    return [twist(a, b) for a, b in zip(np.asarray(v, float).tolist(),
                                        np.asarray(w, float).tolist())]


def twist_stamped(t_ns: int, frame_id: str, v, w) -> TwistStamped:
    """A TwistStamped at ``t_ns``."""
    msg = TwistStamped()
    msg.header.stamp = ns_to_stamp(t_ns)
    msg.header.frame_id = frame_id
    msg.twist = twist(v, w)
    return msg


def transform_stamped(t_ns: int, parent: str, child: str, p, q) -> TransformStamped:
    """A TransformStamped ``parent`` -> ``child`` at ``t_ns``."""
    msg = TransformStamped()
    msg.header.stamp = ns_to_stamp(t_ns)
    msg.header.frame_id = parent
    msg.child_frame_id = child
    tr = msg.transform.translation
    tr.x, tr.y, tr.z = float(p[0]), float(p[1]), float(p[2])
    ro = msg.transform.rotation
    ro.x, ro.y, ro.z, ro.w = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    return msg


def pose_with_covariance_stamped(t_ns: int, frame_id: str, p, q,
                                 covariance) -> PoseWithCovarianceStamped:
    """A PoseWithCovarianceStamped; ``covariance`` (6, 6) in ROS order (x y z rx ry rz)."""
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = ns_to_stamp(t_ns)
    msg.header.frame_id = frame_id
    fill_pose(msg.pose.pose, p, q)
    msg.pose.covariance = np.asarray(covariance, dtype=np.float64).reshape(36)
    return msg
