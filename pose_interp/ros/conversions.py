"""
Messages to plain numbers and back, with stamps as integer nanoseconds.

Readers take a message and return ``(t_ns, p, q, frame_id, child_frame_id, covariance)`` with
``p`` and ``q`` as tuples of floats (x, y, z) and (x, y, z, w), and ``covariance`` the 36 doubles
of the pose's covariance (row-major, ROS order) for the types that carry one, else None: the
node's per-sample path stays free of numpy allocations. (The transforms of a ``TFMessage`` are
read without the last item: ``read_transform_stamped``.) Writers build messages from arrays.
"""

from __future__ import annotations

import array
from typing import Callable

from builtin_interfaces.msg import Time
from geometry_msgs.msg import (
    Point,
    Pose,
    PoseStamped,
    PoseWithCovarianceStamped,
    Quaternion,
    TransformStamped,
    Twist,
    TwistStamped,
)
from nav_msgs.msg import Odometry
import numpy as np
from std_msgs.msg import Header

from pose_interp.core.errors import ConfigError, OutOfRangeError

NS_PER_S = 1_000_000_000

Sample = tuple[int, tuple[float, float, float], tuple[float, float, float, float], str,
               'str | None', 'tuple[float, ...] | None']


def stamp_to_ns(stamp) -> int:
    """``builtin_interfaces/Time`` to int nanoseconds."""
    return stamp.sec * NS_PER_S + stamp.nanosec


#: The stamps a ``builtin_interfaces/Time`` holds: int32 seconds (a larger ``sec`` wraps in the
#: field). A request stamp must also not be negative: no ROS time is (rclcpp refuses one).
MIN_TIME_NS = -(2**31) * NS_PER_S
MAX_TIME_NS = (2**31 - 1) * NS_PER_S + NS_PER_S - 1


def time_problem(t_ns: int, allow_negative: bool = False) -> str:
    """Why ``t_ns`` cannot be sent as a ``builtin_interfaces/Time``, or ``''`` when it can."""
    t = int(t_ns)
    if (MIN_TIME_NS if allow_negative else 0) <= t <= MAX_TIME_NS:
        return ''
    from pose_interp.io.stamps import seconds_text_from_ns

    if t > MAX_TIME_NS:
        side = f'past {MAX_TIME_NS // NS_PER_S} s, the int32 seconds of the message'
    else:
        side = ('before the int32 seconds of the message' if t < MIN_TIME_NS
                else 'negative, which no ROS time is')
    return (f'stamp {seconds_text_from_ns(t)} s ({t} ns) cannot be sent as a ROS Time '
            f'(builtin_interfaces/Time): {side}')


def ns_to_stamp(t_ns: int) -> Time:
    """
    Int nanoseconds to ``builtin_interfaces/Time`` (``nanosec`` in [0, 1e9)).

    Raises
    ------
    OutOfRangeError
        ``t_ns`` is outside the int32 seconds of the message: never wrapped.
    """
    problem = time_problem(t_ns, allow_negative=True)
    if problem:
        raise OutOfRangeError(problem)
    sec, nanosec = divmod(int(t_ns), NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


def ns_to_request_stamp(t_ns: int) -> Time:
    """
    ``ns_to_stamp`` for a stamp a caller asks about: also refuses a negative one.

    Raises
    ------
    OutOfRangeError
        ``t_ns`` is negative or past the int32 seconds (``time_problem``), named.
    """
    problem = time_problem(t_ns)
    if problem:
        raise OutOfRangeError(problem)
    return ns_to_stamp(t_ns)


def negative_stamp_problem(stamps) -> str:
    """
    ``''``, or what is wrong with the first negative ``builtin_interfaces/Time`` of ``stamps``.

    A received Time cannot be past the int32 seconds, but it can be negative, which is no ROS
    time (a client that wrapped a stamp sends one).
    """
    for i, s in enumerate(stamps):
        if s.sec < 0:
            return f'stamps[{i}]: {time_problem(s.sec * NS_PER_S + s.nanosec)}'
    return ''


def stamps_to_ns(stamps) -> list[int]:
    """
    A sequence of ``builtin_interfaces/Time`` to int nanoseconds.

    A list rather than an array: the store answers a few stamps in plain Python, and makes the
    array itself for many.
    """
    return [s.sec * NS_PER_S + s.nanosec for s in stamps]


def _packed(typecode: str, dtype, values) -> array.array:
    # rclpy takes an array.array of the field's typecode as it is; any other sequence it checks
    # and converts element by element, in Python (benchmarks/bench_node.py times both services).
    out = array.array(typecode)
    flat = np.ascontiguousarray(values, dtype=dtype).reshape(-1)
    if flat.size:
        out.frombytes(memoryview(flat).cast('B'))
    return out


def int64_sequence(values) -> array.array:
    """Ints (any shape, flattened in C order) for an ``int64[]`` field."""
    return _packed('q', np.int64, values)


def float64_sequence(values: np.ndarray) -> array.array:
    """An array of any shape, flattened in C order, for a ``float64[]`` field."""
    return _packed('d', np.float64, values)


def uint8_sequence(values: np.ndarray) -> array.array:
    """An array of any shape, flattened in C order, for a ``uint8[]`` field."""
    return _packed('B', np.uint8, values)


def _unpacked(typecode: str, dtype, values) -> np.ndarray:
    if isinstance(values, array.array) and values.typecode == typecode:
        return np.frombuffer(values, dtype=dtype)  # a view: no per-element work
    return np.asarray(values, dtype=dtype).reshape(-1)


def int64_values(values) -> np.ndarray:
    """An ``int64[]`` field (``array.array('q')`` in rclpy) as an (M,) int64 array, uncopied."""
    return _unpacked('q', np.int64, values)


def float64_rows(values, width: int) -> np.ndarray:
    """A ``float64[]`` field as an (M, ``width``) array (a read-only view when packed)."""
    return _unpacked('d', np.float64, values).reshape(-1, width)


def uint8_values(values) -> np.ndarray:
    """A ``uint8[]`` field as an (M,) uint8 array (a read-only view when packed)."""
    return _unpacked('B', np.uint8, values)


def pose_tuple(pose: Pose):
    """``((x, y, z), (qx, qy, qz, qw))`` of a ``geometry_msgs/Pose``."""
    pos = pose.position
    ori = pose.orientation
    return (pos.x, pos.y, pos.z), (ori.x, ori.y, ori.z, ori.w)


def read_pose_stamped(msg: PoseStamped) -> Sample:
    """PoseStamped: no child frame, no covariance."""
    p, q = pose_tuple(msg.pose)
    return stamp_to_ns(msg.header.stamp), p, q, msg.header.frame_id, None, None


def read_pose_with_covariance_stamped(msg: PoseWithCovarianceStamped) -> Sample:
    """PoseWithCovarianceStamped: no child frame; the pose's covariance (36 floats)."""
    p, q = pose_tuple(msg.pose.pose)
    return (stamp_to_ns(msg.header.stamp), p, q, msg.header.frame_id, None,
            tuple(msg.pose.covariance.tolist()))


def read_odometry(msg: Odometry) -> Sample:
    """Odometry: the pose part, with ``child_frame_id`` and the pose's covariance."""
    p, q = pose_tuple(msg.pose.pose)
    return (stamp_to_ns(msg.header.stamp), p, q, msg.header.frame_id, msg.child_frame_id,
            tuple(msg.pose.covariance.tolist()))


def read_transform_stamped(msg: TransformStamped) -> Sample:
    """TransformStamped: translation and rotation, with ``child_frame_id``."""
    tr = msg.transform.translation
    ro = msg.transform.rotation
    return (stamp_to_ns(msg.header.stamp), (tr.x, tr.y, tr.z), (ro.x, ro.y, ro.z, ro.w),
            msg.header.frame_id, msg.child_frame_id)


def read_transform_stamped_sample(msg: TransformStamped) -> Sample:
    """TransformStamped as a source's sample: ``read_transform_stamped``, no covariance."""
    return (*read_transform_stamped(msg), None)


MESSAGE_TYPES: dict[str, tuple[type, Callable]] = {
    'PoseStamped': (PoseStamped, read_pose_stamped),
    'PoseWithCovarianceStamped': (PoseWithCovarianceStamped, read_pose_with_covariance_stamped),
    'Odometry': (Odometry, read_odometry),
    'TransformStamped': (TransformStamped, read_transform_stamped_sample),
}
#: The types whose samples carry a pose covariance.
COVARIANCE_TYPES = ('PoseWithCovarianceStamped', 'Odometry')


def tf_message_type() -> type:
    """``tf2_msgs/TFMessage``, for TF sources and TF outputs (tf2_msgs is not on pip).

    Raises
    ------
    ConfigError
        When tf2_msgs is not installed.
    """
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError as err:
        raise ConfigError('TF sources and TF outputs need tf2_msgs, which is not installed '
                          '(make setup builds a fallback into .venv)') from err
    return TFMessage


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


def _slots_are(cls: type, names: tuple[str, ...]) -> bool:
    return set(names) <= set(getattr(cls, '__slots__', ()))


# rosidl's generated classes keep each field ``f`` in a slot ``_f`` (plus ``_check_fields``);
# filling the slots directly skips the constructors' keyword handling and default
# sub-messages, which dominate building the thousands of poses one GetPose answer may hold
# (benchmarks/bench_node.py times the node's handling of a 1000-stamp call). Where the layout
# differs (another rosidl), the ordinary constructors are used.
_FAST_MESSAGES = all((
    _slots_are(Time, ('_sec', '_nanosec', '_check_fields')),
    _slots_are(Header, ('_stamp', '_frame_id', '_check_fields')),
    _slots_are(Point, ('_x', '_y', '_z', '_check_fields')),
    _slots_are(Quaternion, ('_x', '_y', '_z', '_w', '_check_fields')),
    _slots_are(Pose, ('_position', '_orientation', '_check_fields')),
    _slots_are(PoseStamped, ('_header', '_pose', '_check_fields')),
))
_new = object.__new__


def _fast_pose_stamped(stamp: Time, frame_id: str, row: list) -> PoseStamped:
    point = _new(Point)
    point._check_fields = False
    point._x, point._y, point._z = row[0], row[1], row[2]
    quat = _new(Quaternion)
    quat._check_fields = False
    quat._x, quat._y, quat._z, quat._w = row[3], row[4], row[5], row[6]
    pose = _new(Pose)
    pose._check_fields = False
    pose._position, pose._orientation = point, quat
    header = _new(Header)
    header._check_fields = False
    header._stamp, header._frame_id = stamp, frame_id
    msg = _new(PoseStamped)
    msg._check_fields = False
    msg._header, msg._pose = header, pose
    return msg


def _fast_time(t_ns: int) -> Time:
    sec, nanosec = divmod(t_ns, NS_PER_S)
    stamp = _new(Time)
    stamp._check_fields = False
    stamp._sec, stamp._nanosec = sec, nanosec
    return stamp


def _slow_pose_stamped(stamp: Time, frame_id: str, row: list) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    fill_pose(msg.pose, row[:3], row[3:])
    return msg


_build_pose_stamped = _fast_pose_stamped if _FAST_MESSAGES else _slow_pose_stamped
_make_time = _fast_time if _FAST_MESSAGES else ns_to_stamp


def pose_stamped(t_ns: int, frame_id: str, p, q) -> PoseStamped:
    """A PoseStamped at ``t_ns`` from position ``p`` (3,) and orientation ``q`` (4,)."""
    return _build_pose_stamped(_make_time(int(t_ns)), frame_id,
                               [float(x) for x in (*p[:3], *q[:4])])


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
    rows = np.concatenate([np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64)],
                          axis=1).tolist()
    if stamps is None:
        stamps = [_make_time(t) for t in np.asarray(t_ns, dtype=np.int64).tolist()]
    build = _build_pose_stamped
    return [build(stamps[i], frame_id, row) for i, row in enumerate(rows)]


def pose_stamped_row(stamp: Time, frame_id: str, p: tuple, q: tuple) -> PoseStamped:
    """One PoseStamped from plain floats ``p`` (3) and ``q`` (4), reusing ``stamp``."""
    return _build_pose_stamped(stamp, frame_id, (*p, *q))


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


def covariance_field(cov) -> np.ndarray:
    """
    A (6, 6) covariance as a message's ``covariance`` field: 36 row-major values.

    No covariance (NaN, as the store gives it) becomes all zeros, ROS's "covariance unknown"
    (a consumer reading NaN as a variance would take it for a number; the node itself reads
    all zeros back as no covariance).
    """
    values = np.asarray(cov, dtype=np.float64).reshape(36)
    if np.isnan(values).any():
        return np.zeros(36)
    return values


def pose_with_covariance_stamped(t_ns: int, frame_id: str, p, q,
                                 covariance) -> PoseWithCovarianceStamped:
    """A PoseWithCovarianceStamped; ``covariance`` (6, 6) in ROS order (x y z rx ry rz)."""
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = ns_to_stamp(t_ns)
    msg.header.frame_id = frame_id
    fill_pose(msg.pose.pose, p, q)
    msg.pose.covariance = np.asarray(covariance, dtype=np.float64).reshape(36)
    return msg
