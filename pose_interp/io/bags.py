"""
ROS bags in and out, through rosbags.

Inputs: rosbag2 (a directory with ``metadata.yaml``, a bare ``.mcap`` or ``.db3``) and ROS 1
``.bag``.

Poses come from topics of type PoseStamped, PoseWithCovarianceStamped, Odometry,
TransformStamped and tf2_msgs/TFMessage (one ``parent -> child`` edge, from ``/tf`` or, for a
static transform, ``/tf_static``). Stamps are the messages' header stamps as int nanoseconds
(``sec * 10**9 + nanosec``), never bag receive times and never floats. Message definitions come
from the bag where it has them (ROS 1 and MCAP do), else from ``Stores.ROS2_JAZZY`` (never
``Stores.LATEST``, which now means a newer distribution). PoseWithCovarianceStamped and Odometry
also give each pose's covariance (``Trajectory.covariance``, NaN where a message's is not usable).

Writing makes a rosbag2 bag of PoseStamped (or, with covariances, PoseWithCovarianceStamped) in
MCAP storage, as a directory (``metadata.yaml`` and
the ``.mcap``) or, for a path ending in ``.mcap``, the bare file. The bag is written beside the
target under a temporary name and renamed at the end, so an interrupted run never leaves a
half-written output that looks complete.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator, Sequence
import contextlib
import dataclasses
import os
from pathlib import Path
import shutil
import struct
import tempfile

import numpy as np

from pose_interp.core.errors import ShapeError
from pose_interp.core.samples import NS_PER_S
from pose_interp.io.errors import InputFileError, OutputExistsError, TopicError
from pose_interp.io.staging import STAGING_SUFFIX, remove_stale_staging, staging_prefix
from pose_interp.io.trajectory_files import RowChecker, Trajectory, check_poses, finish_rows

POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
POSE_COV_STAMPED = 'geometry_msgs/msg/PoseWithCovarianceStamped'
ODOMETRY = 'nav_msgs/msg/Odometry'
TRANSFORM_STAMPED = 'geometry_msgs/msg/TransformStamped'
TF_MESSAGE = 'tf2_msgs/msg/TFMessage'
POSE_TYPES = (POSE_STAMPED, POSE_COV_STAMPED, ODOMETRY, TRANSFORM_STAMPED, TF_MESSAGE)
# The pose types that carry a 6x6 covariance beside the pose.
COVARIANCE_TYPES = (POSE_COV_STAMPED, ODOMETRY)
TF_TOPIC = '/tf'
TF_STATIC_TOPIC = '/tf_static'
# rosbag2 metadata version that Jazzy's rosbag2 reads and writes.
ROSBAG2_VERSION = 8
# info: a gap is a step between messages longer than this many times the topic's median step.
GAP_FACTOR = 5.0
_CDR_HEADER = struct.Struct('<4xiI')


def _typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def _check_bag_path(path: Path) -> None:
    if not path.exists():
        raise InputFileError(f'{path}: no such bag')
    if path.is_dir():
        if not (path / 'metadata.yaml').is_file():
            raise InputFileError(f'{path}: a directory without metadata.yaml is not a rosbag2 bag')
    elif path.suffix not in ('.mcap', '.db3', '.bag'):
        raise InputFileError(
            f'{path}: not a bag (expected a rosbag2 directory, .mcap, .db3 or ROS 1 .bag)')


def is_bag_path(path: str | os.PathLike[str]) -> bool:
    """True when ``path`` names a bag by its shape (directory with metadata, .mcap/.db3/.bag)."""
    path = Path(path)
    if path.is_dir():
        return (path / 'metadata.yaml').is_file()
    return path.suffix in ('.mcap', '.db3', '.bag')


@contextlib.contextmanager
def open_bag(path: str | os.PathLike[str]):
    """
    A rosbags ``AnyReader`` opened on one bag, with errors turned into :class:`InputFileError`.

    Yields
    ------
    rosbags.highlevel.AnyReader
    """
    from rosbags.highlevel import AnyReader
    path = Path(path)
    _check_bag_path(path)
    try:
        reader = AnyReader([path], default_typestore=_typestore())
        reader.open()
    except Exception as err:  # rosbags raises several unrelated classes for corrupt files.
        raise InputFileError(f'{path}: cannot open as a bag: {_one_line(err)}') from err
    try:
        yield reader
    except (InputFileError, TopicError):
        raise
    except Exception as err:
        if isinstance(err, MemoryError):
            raise
        raise InputFileError(f'{path}: cannot read the bag: {_one_line(err)}') from err
    finally:
        with contextlib.suppress(Exception):
            reader.close()


def _one_line(err: BaseException) -> str:
    text = ' '.join(str(err).split()) or type(err).__name__
    return f'{type(err).__name__}: {text}'


@dataclasses.dataclass(frozen=True)
class TopicInfo:
    """
    One topic of a bag: name, message type, message count, and whether it was latched.

    ``latched`` is True for ``/tf_static`` and for topics recorded with a transient-local QoS
    (or ROS 1 latching), so a player can offer them the same way.
    """

    topic: str
    msgtype: str
    count: int
    latched: bool = False


def list_topics(path: str | os.PathLike[str]) -> list[TopicInfo]:
    """The topics of a bag, sorted by name."""
    with open_bag(path) as reader:
        return _topics(reader)


def _topics(reader) -> list[TopicInfo]:
    counts: Counter[tuple[str, str]] = Counter()
    latched: set[str] = set()
    for con in reader.connections:
        counts[(con.topic, con.msgtype)] += con.msgcount
        if _is_latched(con):
            latched.add(con.topic)
    return [TopicInfo(t, m, c, t in latched) for (t, m), c in sorted(counts.items())]


def _describe_topics(topics: Sequence[TopicInfo]) -> str:
    if not topics:
        return 'the bag has no topics'
    return 'topics present: ' + ', '.join(f'{t.topic} ({t.msgtype}, {t.count})' for t in topics)


def _find_topic(reader, path: Path, topic: str) -> TopicInfo:
    topics = _topics(reader)
    for info in topics:
        if info.topic == topic:
            return info
    # Topic names without a leading '/' are common in converted ROS 1 bags; accept either.
    alt = topic[1:] if topic.startswith('/') else '/' + topic
    for info in topics:
        if info.topic == alt:
            return info
    raise TopicError(f'{path}: no topic {topic!r}; {_describe_topics(topics)}')


def _messages(reader, topics: Sequence[str]):
    cons = [c for c in reader.connections if c.topic in topics]
    return reader.messages(connections=cons)


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def _pose_rows(msgtype: str, msg) -> tuple[str, str, tuple[float, ...]] | None:
    """(frame_id, child_frame_id, (px, py, pz, qx, qy, qz, qw)) of a single-pose message."""
    if msgtype == POSE_STAMPED:
        pose, child = msg.pose, ''
    elif msgtype == POSE_COV_STAMPED:
        pose, child = msg.pose.pose, ''
    elif msgtype == ODOMETRY:
        pose, child = msg.pose.pose, msg.child_frame_id
    else:
        return None
    p, q = pose.position, pose.orientation
    return msg.header.frame_id, child, (p.x, p.y, p.z, q.x, q.y, q.z, q.w)


def _transform_row(tf) -> tuple[float, ...]:
    p, q = tf.transform.translation, tf.transform.rotation
    return (p.x, p.y, p.z, q.x, q.y, q.z, q.w)


def read_bag_poses(path: str | os.PathLike[str], topic: str | None = None, *,
                   parent: str | None = None, child: str | None = None,
                   skip_invalid: bool = False, order: str = 'sort') -> Trajectory:
    """
    Poses of one source in a bag, with header stamps in int nanoseconds.

    Parameters
    ----------
    path : path-like
        The bag.
    topic : str or None
        A topic of a pose type. None: the only pose topic of the bag, or ``/tf`` (then
        ``/tf_static``) when ``parent`` and ``child`` are given.
    parent, child : str or None
        For TF topics: the edge ``parent -> child`` (``header.frame_id``, ``child_frame_id``).
        May be omitted when the topic holds one edge only.
    skip_invalid : bool
        Drop and count messages that cannot be a pose (NaN, zero quaternion) instead of refusing.
    order : {'sort', 'strict', 'keep'}
        Stamp-order policy, as for trajectory files.

    Returns
    -------
    Trajectory
        ``fmt`` is the message type; ``frame_id`` and ``child_frame_id`` are filled;
        ``static`` is True for an edge found only in ``/tf_static`` (one sample, valid always).

    Raises
    ------
    TopicError
        The topic is absent (the message lists the topics present), of a type that carries no
        pose, or the edge is absent (the message lists the edges present).
    InputFileError
        The bag cannot be read, or a message cannot be a pose.
    """
    path = Path(path)
    with open_bag(path) as reader:
        topics = _topics(reader)
        if topic is None:
            topic = _default_topic(path, topics, parent, child)
        info = _find_topic(reader, path, topic)
        if info.msgtype not in POSE_TYPES:
            raise TopicError(
                f'{path}: topic {info.topic!r} is {info.msgtype}, which carries no pose; pose '
                f'types: {", ".join(POSE_TYPES)}; {_describe_topics(topics)}')
        if info.msgtype == TF_MESSAGE:
            return _read_tf(reader, path, info, topics, parent, child, skip_invalid, order)
        rows: list[tuple[float, ...]] = []
        stamps: list[int] = []
        covs: list[np.ndarray] | None = [] if info.msgtype in COVARIANCE_TYPES else None
        frames: Counter[tuple[str, str]] = Counter()
        for con, _, raw in _messages(reader, [info.topic]):
            msg = reader.deserialize(raw, con.msgtype)
            if info.msgtype == TRANSFORM_STAMPED:
                frame, kid, row = msg.header.frame_id, msg.child_frame_id, _transform_row(msg)
            else:
                frame, kid, row = _pose_rows(info.msgtype, msg)
            if covs is not None:
                covs.append(np.asarray(msg.pose.covariance, dtype=np.float64))
            frames[(frame, kid)] += 1
            stamps.append(_stamp_ns(msg.header.stamp))
            rows.append(row)
        frame_id, child_frame_id = frames.most_common(1)[0][0] if frames else ('', '')
        return _to_trajectory(path, info, stamps, rows, skip_invalid, order,
                              frame_id, child_frame_id, static=False, covs=covs)


def _default_topic(path: Path, topics: Sequence[TopicInfo], parent: str | None,
                   child: str | None) -> str:
    if parent is not None or child is not None:
        if any(t.topic == TF_TOPIC for t in topics):
            return TF_TOPIC
        if any(t.topic == TF_STATIC_TOPIC for t in topics):
            return TF_STATIC_TOPIC
    candidates = [t for t in topics if t.msgtype in POSE_TYPES and t.msgtype != TF_MESSAGE]
    if len(candidates) == 1:
        return candidates[0].topic
    if not candidates and any(t.msgtype == TF_MESSAGE for t in topics):
        return TF_TOPIC if any(t.topic == TF_TOPIC for t in topics) else [
            t.topic for t in topics if t.msgtype == TF_MESSAGE][0]
    raise TopicError(f'{path}: choose a topic (--topic); {_describe_topics(topics)}')


def _read_tf(reader, path: Path, info: TopicInfo, topics: Sequence[TopicInfo],
             parent: str | None, child: str | None, skip_invalid: bool, order: str,
             ) -> Trajectory:
    wanted = [info.topic]
    static_topic = next((t.topic for t in topics if t.topic == TF_STATIC_TOPIC), None)
    if info.topic != TF_STATIC_TOPIC and static_topic is not None:
        wanted.append(static_topic)
    edges: Counter[tuple[str, str, bool]] = Counter()
    rows: list[tuple[float, ...]] = []
    stamps: list[int] = []
    static_rows: list[tuple[float, ...]] = []
    static_stamps: list[int] = []
    want_parent = None if parent is None else parent.lstrip('/')
    want_child = None if child is None else child.lstrip('/')
    for con, _, raw in _messages(reader, wanted):
        msg = reader.deserialize(raw, con.msgtype)
        is_static = con.topic == TF_STATIC_TOPIC
        for tf in msg.transforms:
            key = (tf.header.frame_id.lstrip('/'), tf.child_frame_id.lstrip('/'))
            edges[key + (is_static,)] += 1
            if (want_parent is not None and key[0] != want_parent) or (
                    want_child is not None and key[1] != want_child):
                continue
            if is_static and con.topic != info.topic:
                static_rows.append(_transform_row(tf))
                static_stamps.append(_stamp_ns(tf.header.stamp))
            else:
                rows.append(_transform_row(tf))
                stamps.append(_stamp_ns(tf.header.stamp))
    matched = {(e[0], e[1]) for e in edges
               if (want_parent is None or e[0] == want_parent)
               and (want_child is None or e[1] == want_child)}
    listing = ', '.join(f'{a} -> {b}{" (static)" if s else ""} ({n})'
                        for (a, b, s), n in sorted(edges.items())) or 'none'
    if len(matched) > 1:
        raise TopicError(f'{path}: topic {info.topic!r} holds several transforms; choose one with '
                         f'--parent and --child; transforms present: {listing}')
    if not matched:
        raise TopicError(f'{path}: no transform {parent or "*"} -> {child or "*"} on '
                         f'{", ".join(wanted)}; transforms present: {listing}')
    frame_id, child_frame_id = matched.pop()
    static = not rows
    if static:
        # A static transform holds at every time: keep the latest one published.
        rows, stamps = static_rows[-1:], static_stamps[-1:]
    return _to_trajectory(path, info, stamps, rows, skip_invalid, order, frame_id,
                          child_frame_id, static=static or info.topic == TF_STATIC_TOPIC)


def _to_trajectory(path: Path, info: TopicInfo, stamps: list[int], rows: list[tuple[float, ...]],
                   skip_invalid: bool, order: str, frame_id: str, child_frame_id: str,
                   static: bool, covs: list[np.ndarray] | None = None) -> Trajectory:
    if not rows:
        raise TopicError(f'{path}: topic {info.topic!r} has no messages')
    values = np.array(rows, dtype=np.float64).reshape(-1, 7)
    p_xyz, q_xyzw = values[:, :3], values[:, 3:]
    numbers = np.arange(1, len(rows) + 1)
    # Messages are numbered from 1 on the topic: '{bag} topic /pose message:2: ...'.
    checker = RowChecker(f'{path} topic {info.topic} message', skip_invalid)
    good = check_poses(numbers, p_xyz, q_xyzw, np.ones(len(rows), bool), checker)
    covariance, reasons = (None, {}) if covs is None else usable_covariances(covs)
    return finish_rows(np.array(stamps, dtype=np.int64), p_xyz, q_xyzw, numbers, good, checker,
                       order, f'{path}: topic {info.topic!r} has no valid poses', path=path,
                       fmt=info.msgtype, topic=info.topic, frame_id=frame_id,
                       child_frame_id=child_frame_id, static=static, covariance=covariance,
                       covariance_dropped=reasons)


def usable_covariances(covs: Sequence) -> tuple[np.ndarray, dict[str, int]]:
    """
    Messages' covariance fields (36 values each) as (N, 6, 6), NaN where one is not usable.

    Each is judged by the core's one rule (``check_covariance``: all zeros or a -1 first element
    mean none, NaN/inf, asymmetric or not positive semi-definite is invalid); the pose is kept
    either way. Returns the array and the count of each reason a covariance was left out.
    """
    from pose_interp.core.samples import check_covariance

    out = np.full((len(covs), 6, 6), np.nan)
    reasons: Counter[str] = Counter()
    for i, values in enumerate(covs):
        cov, reason = check_covariance(np.asarray(values, dtype=np.float64).reshape(6, 6), i)
        if cov is not None:
            out[i] = cov
        if reason is not None:
            reasons[reason] += 1
    return out, dict(reasons)


def read_bag_stamps(path: str | os.PathLike[str], topic: str) -> np.ndarray:
    """
    Header stamps (int64 ns, bag order) of every message on a topic whose type has a header.

    Raises
    ------
    TopicError
        The topic is absent (the topics present are listed) or its type has no header.
    """
    path = Path(path)
    with open_bag(path) as reader:
        info = _find_topic(reader, path, topic)
        fields = reader.typestore.fielddefs.get(info.msgtype)
        first = fields[1][0] if fields and fields[1] else None
        if first is None or first[0] != 'header':
            raise TopicError(f'{path}: topic {info.topic!r} is {info.msgtype}, which has no '
                             f'header stamp')
        out = []
        for con, _, raw in _messages(reader, [info.topic]):
            if reader.is2 and con.ext.serialization_format == 'cdr' and len(raw) >= 12:
                # The header is the first field: after the 4-byte CDR encapsulation come
                # int32 sec and uint32 nanosec, so images need not be deserialised.
                sec, nanosec = _CDR_HEADER.unpack_from(raw, 0)
                out.append(sec * NS_PER_S + nanosec)
            else:
                out.append(_stamp_ns(reader.deserialize(raw, con.msgtype).header.stamp))
        if not out:
            raise TopicError(f'{path}: topic {info.topic!r} has no messages')
        return np.array(out, dtype=np.int64)


@dataclasses.dataclass(frozen=True)
class TopicSummary:
    """What ``pose-interp info`` prints for one topic (times from the bag's log stamps)."""

    topic: str
    msgtype: str
    count: int
    first_ns: int | None
    last_ns: int | None
    rate_hz: float | None
    median_dt_s: float | None
    gaps: int
    max_gap_s: float | None
    edges: tuple[tuple[str, str, int], ...] = ()
    #: The same from the messages' header stamps (a TF message: its latest transform's), the
    #: times every other command works on; None for a type without a header.
    header: HeaderStamps | None = None


@dataclasses.dataclass(frozen=True)
class HeaderStamps:
    """First and last header stamp (ns, None without messages) and their :class:`StampStats`."""

    first_ns: int | None
    last_ns: int | None
    stats: StampStats


@dataclasses.dataclass(frozen=True)
class StampStats:
    """Rate, median step, gap count and largest step of a run of stamps (None: too few)."""

    rate_hz: float | None
    median_dt_s: float | None
    gaps: int
    max_gap_s: float | None


def stamp_stats(t_ns: np.ndarray) -> StampStats:
    """
    The :class:`StampStats` of sorted int64 stamps (``info`` prints them for topics and files).

    A gap is a step longer than ``GAP_FACTOR`` times the median step.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    if t.size < 2:
        return StampStats(None, None, 0, None)
    dt = np.diff(t) / NS_PER_S
    span = (int(t[-1]) - int(t[0])) / NS_PER_S
    median = float(np.median(dt))
    gaps = int(np.count_nonzero(dt > GAP_FACTOR * median)) if median > 0 else 0
    return StampStats((t.size - 1) / span if span > 0 else None, median, gaps, float(dt.max()))


# A ROS 1 message with a header starts with uint32 seq, then the stamp as uint32 sec, nsec.
_ROS1_HEADER = struct.Struct('<4xII')


def _has_header(reader, msgtype: str) -> bool:
    fields = reader.typestore.fielddefs.get(msgtype)
    first = fields[1][0] if fields and fields[1] else None
    return first is not None and first[0] == 'header'


def _header_ns(reader, con, raw) -> int:
    """The header stamp of one message, read from its bytes where the layout is known."""
    if reader.is2 and con.ext.serialization_format == 'cdr' and len(raw) >= 12:
        sec, nanosec = _CDR_HEADER.unpack_from(raw, 0)
        return sec * NS_PER_S + nanosec
    if not reader.is2 and len(raw) >= 12:
        sec, nanosec = _ROS1_HEADER.unpack_from(raw, 0)
        return sec * NS_PER_S + nanosec
    return _stamp_ns(reader.deserialize(raw, con.msgtype).header.stamp)


def bag_summary(path: str | os.PathLike[str]
                ) -> tuple[int | None, int | None, list[TopicSummary]]:
    """
    Start, end (ns) and per-topic counts, rates and gaps of a bag; TF topics list their edges.

    Start and end are the bag's log (receive) times, None for a bag without messages. A topic
    whose type has a header (and a TF topic) also gets the same figures from its header stamps
    (``TopicSummary.header``). A gap is a step longer than ``GAP_FACTOR`` times the topic's
    median step.
    """
    path = Path(path)
    with open_bag(path) as reader:
        topics = _topics(reader)
        times: dict[str, list[int]] = {t.topic: [] for t in topics}
        headed = {t.topic for t in topics if t.msgtype != TF_MESSAGE and
                  _has_header(reader, t.msgtype)}
        stamps: dict[str, list[int]] = {t.topic: [] for t in topics
                                        if t.topic in headed or t.msgtype == TF_MESSAGE}
        edges: dict[str, Counter[tuple[str, str]]] = {
            t.topic: Counter() for t in topics if t.msgtype == TF_MESSAGE}
        for con, t_log, raw in reader.messages():
            times[con.topic].append(t_log)
            if con.topic in headed:
                stamps[con.topic].append(_header_ns(reader, con, raw))
            elif con.topic in edges:
                msg = reader.deserialize(raw, con.msgtype)
                for tf in msg.transforms:
                    edges[con.topic][(tf.header.frame_id, tf.child_frame_id)] += 1
                if msg.transforms:
                    stamps[con.topic].append(max(_stamp_ns(tf.header.stamp)
                                                 for tf in msg.transforms))
        count = sum(len(v) for v in times.values())
        # rosbags gives an empty bag start 2**63 - 1 and end 0
        start, end = (reader.start_time, reader.end_time) if count else (None, None)
    out = []
    for info in topics:
        t = np.sort(np.array(times[info.topic], dtype=np.int64))
        first = int(t[0]) if t.size else None
        last = int(t[-1]) if t.size else None
        stats = stamp_stats(t)
        header = None
        if info.topic in stamps:
            h = np.sort(np.array(stamps[info.topic], dtype=np.int64))
            header = HeaderStamps(int(h[0]) if h.size else None, int(h[-1]) if h.size else None,
                                  stamp_stats(h))
        tf_edges = tuple((a, b, n) for (a, b), n in sorted(edges.get(info.topic, {}).items()))
        out.append(TopicSummary(info.topic, info.msgtype, info.count, first, last, stats.rate_hz,
                                stats.median_dt_s, stats.gaps, stats.max_gap_s, tf_edges,
                                header))
    return start, end, out


@dataclasses.dataclass(frozen=True)
class RawMessage:
    """One message as CDR bytes, for republishing."""

    topic: str
    msgtype: str
    log_ns: int
    cdr: bytes


def iter_cdr_messages(path: str | os.PathLike[str], topics: Sequence[str] | None = None,
                      ) -> Iterator[RawMessage]:
    """
    The messages of a bag in log-time order as CDR bytes (ROS 1 messages are converted).

    Raises
    ------
    TopicError
        A requested topic is absent (the topics present are listed).
    """
    path = Path(path)
    with open_bag(path) as reader:
        present = _topics(reader)
        if topics:
            names = [_find_topic(reader, path, t).topic for t in topics]
        else:
            names = [t.topic for t in present]
        cons = [c for c in reader.connections if c.topic in names]
        ros1_store = None if reader.is2 else _ros1_to_cdr_store(reader)
        for con, t_log, raw in reader.messages(connections=cons):
            if reader.is2:
                cdr = bytes(raw)
            else:
                cdr = bytes(ros1_store.ros1_to_cdr(raw, con.msgtype))
            yield RawMessage(con.topic, con.msgtype, int(t_log), cdr)


def _is_latched(con) -> bool:
    from rosbags.interfaces import QosDurability
    qos = getattr(con.ext, 'offered_qos_profiles', None) or []
    ros1_latch = getattr(con.ext, 'latching', 0)
    return con.topic == TF_STATIC_TOPIC or bool(ros1_latch) or any(
        q.durability == QosDurability.TRANSIENT_LOCAL for q in qos)


def latched_topics(path: str | os.PathLike[str]) -> set[str]:
    """Topics recorded as latched: ``/tf_static``, transient-local QoS, ROS 1 latching."""
    return {info.topic for info in list_topics(path) if info.latched}


def _ros1_to_cdr_store(reader):
    """
    The bag's own types with the ROS 2 ``std_msgs/msg/Header``.

    rosbags' ``ros1_to_cdr`` reads the ROS 1 header (with ``seq``) and writes the ROS 2 one when
    the store it runs on has the ROS 2 definition; the reader's store has the ROS 1 one.
    """
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.EMPTY)
    store.register({**reader.typestore.fielddefs,
                    'std_msgs/msg/Header': _typestore().fielddefs['std_msgs/msg/Header']})
    return store


def _pose_stamped_cdr(typestore, t_ns: np.ndarray, p_xyz: np.ndarray, q_xyzw: np.ndarray,
                      frame_id: str) -> Iterator[bytes]:
    cls = typestore.types
    header_t = cls['std_msgs/msg/Header']
    time_t = cls['builtin_interfaces/msg/Time']
    pose_t = cls[POSE_STAMPED]
    pose_inner = cls['geometry_msgs/msg/Pose']
    point_t = cls['geometry_msgs/msg/Point']
    quat_t = cls['geometry_msgs/msg/Quaternion']
    for t, p, q in zip(t_ns.tolist(), p_xyz.tolist(), q_xyzw.tolist()):
        sec, nanosec = divmod(t, NS_PER_S)
        msg = pose_t(
            header=header_t(stamp=time_t(sec=sec, nanosec=nanosec), frame_id=frame_id),
            pose=pose_inner(position=point_t(x=p[0], y=p[1], z=p[2]),
                            orientation=quat_t(x=q[0], y=q[1], z=q[2], w=q[3])))
        yield bytes(typestore.serialize_cdr(msg, POSE_STAMPED))


def _pose_cov_stamped_cdr(typestore, t_ns: np.ndarray, p_xyz: np.ndarray, q_xyzw: np.ndarray,
                          cov: np.ndarray, frame_id: str) -> Iterator[bytes]:
    cls = typestore.types
    header_t = cls['std_msgs/msg/Header']
    time_t = cls['builtin_interfaces/msg/Time']
    msg_t = cls[POSE_COV_STAMPED]
    with_cov_t = cls['geometry_msgs/msg/PoseWithCovariance']
    pose_inner = cls['geometry_msgs/msg/Pose']
    point_t = cls['geometry_msgs/msg/Point']
    quat_t = cls['geometry_msgs/msg/Quaternion']
    flat = cov.reshape(-1, 36)
    # no covariance (NaN) is written as all zeros, ROS's "covariance unknown", which readers
    # (this one too) take for none; a NaN would be read as invalid
    unknown = np.isnan(flat).any(axis=1)
    for i, (t, p, q) in enumerate(zip(t_ns.tolist(), p_xyz.tolist(), q_xyzw.tolist())):
        sec, nanosec = divmod(t, NS_PER_S)
        values = np.zeros(36) if unknown[i] else np.array(flat[i])
        msg = msg_t(
            header=header_t(stamp=time_t(sec=sec, nanosec=nanosec), frame_id=frame_id),
            pose=with_cov_t(pose=pose_inner(position=point_t(x=p[0], y=p[1], z=p[2]),
                                            orientation=quat_t(x=q[0], y=q[1], z=q[2], w=q[3])),
                            covariance=values))
        yield bytes(typestore.serialize_cdr(msg, POSE_COV_STAMPED))


def write_pose_bag(path: str | os.PathLike[str], t_ns: np.ndarray, p_xyz: np.ndarray,
                   q_xyzw: np.ndarray, *, topic: str = '/pose', frame_id: str = 'map',
                   force: bool = False, covariance: np.ndarray | None = None) -> Path:
    """
    Write poses as a rosbag2 (MCAP storage) bag of PoseStamped, atomically.

    With ``covariance`` the messages are PoseWithCovarianceStamped instead.

    Parameters
    ----------
    path : path-like
        ``*.mcap``: one bare MCAP file (readable without metadata, like rosbag2's own
        recordings); anything else: a rosbag2 directory.
    t_ns : array_like, int64, shape (N,)
        Header stamps, also used as log times.
    p_xyz : array_like, shape (N, 3)
    q_xyzw : array_like, shape (N, 4)
    topic, frame_id : str
    force : bool
        Replace an existing output.
    covariance : array_like, shape (N, 6, 6), optional
        Each pose's covariance (ROS order); a NaN one is written as all zeros ("unknown").

    Returns
    -------
    pathlib.Path

    Raises
    ------
    OutputExistsError
        The output exists and ``force`` is False.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    path = Path(path)
    if (path.exists() or path.is_symlink()) and not force:
        raise OutputExistsError(f'{path}: exists; pass force / --force to overwrite')
    folder = path.parent if str(path.parent) else Path('.')
    if not folder.is_dir():
        raise InputFileError(f'{path}: folder {folder} does not exist')
    t = np.asarray(t_ns, dtype=np.int64)
    p = np.asarray(p_xyz, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(q_xyzw, dtype=np.float64).reshape(-1, 4)
    if t.ndim != 1 or p.shape[0] != t.shape[0] or q.shape[0] != t.shape[0]:
        raise ShapeError(f'stamps {t.shape}, positions {p.shape}, quaternions {q.shape} differ')
    if covariance is not None:
        cov = np.asarray(covariance, dtype=np.float64)
        if cov.shape != (t.shape[0], 6, 6):
            raise ShapeError(f'covariance must be ({t.shape[0]}, 6, 6), got {cov.shape}')
        msgtype, payloads = POSE_COV_STAMPED, _pose_cov_stamped_cdr
        extra = (cov,)
    else:
        msgtype, payloads, extra = POSE_STAMPED, _pose_stamped_cdr, ()
    store = _typestore()
    remove_stale_staging(path)
    staging = Path(tempfile.mkdtemp(prefix=staging_prefix(path), suffix=STAGING_SUFFIX,
                                    dir=folder))
    try:
        bag_dir = staging / (path.stem if path.suffix == '.mcap' else path.name)
        with Writer(bag_dir, version=ROSBAG2_VERSION,
                    storage_plugin=StoragePlugin.MCAP) as writer:
            con = writer.add_connection(topic, msgtype, typestore=store)
            for stamp, data in zip(t.tolist(), payloads(store, t, p, q, *extra, frame_id)):
                writer.write(con, stamp, data)
        if path.suffix == '.mcap':
            produced = next(bag_dir.glob('*.mcap'))
            if path.is_dir() and not path.is_symlink():
                raise OutputExistsError(f'{path}: is a directory; not replacing it with a file')
            os.replace(produced, path)
        else:
            if path.exists() or path.is_symlink():
                _replace_tree(bag_dir, path)
            else:
                os.rename(bag_dir, path)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return path


def _replace_tree(new: Path, target: Path) -> None:
    """Swap a finished directory in for an existing output (``force``)."""
    trash = Path(tempfile.mkdtemp(prefix=f'.{target.name}.old.', dir=target.parent))
    os.rename(target, trash / 'old')
    try:
        os.rename(new, target)
    except BaseException:
        os.rename(trash / 'old', target)
        raise
    finally:
        shutil.rmtree(trash, ignore_errors=True)
