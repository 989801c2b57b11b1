"""
The pose of a serialized message, read straight from its CDR bytes.

rclpy turns every message it takes into Python objects, field by field: for a ``PoseStamped``
that costs about as much as the rest of the node's work on the sample (benchmarks/bench_ingest.py
measured 92 us a sample delivered against 49 us for the same subscription taking bytes). The
node therefore subscribes to its pose sources with ``raw=True`` and reads the few fields it uses
here: the stamp, ``frame_id``, the child frame where the type has one, seven doubles, and the
36 doubles of the covariance that follow them in ``PoseWithCovarianceStamped`` and ``Odometry``
(a fixed-size array: no length, aligned already); the same but the covariance for each transform
of a ``tf2_msgs/TFMessage`` on the TF topics, which the node reads with the compiled reader of
``ros/_ext/tfmessage.c`` (:class:`TfMessageReader`; the struct reader here is its reference).

The layouts are the OMG CDR (XCDR1) ones that the ROS 2 middlewares use: a 4-byte encapsulation
header (``00 01``: little-endian, ``00 00``: big-endian), then the fields in order, each aligned
to its own size counted from the end of that header; a string is a uint32 length (its NUL
included) and the bytes. Anything else (another encapsulation, a truncated or malformed buffer)
goes through ``rclpy.serialization.deserialize_message`` and the object reader, so a message this
module cannot read is read the slow way, never wrongly or not at all. A buffer that neither can
read (truncated, header only, a string length past the end, garbage) raises
:class:`MalformedMessageError`, which the node counts as ``malformed``, not as lost.
"""

from __future__ import annotations

import struct
from typing import Callable

from rclpy.serialization import deserialize_message

from pose_interp.core.errors import PoseInterpError
from pose_interp.ros import conversions as conv
from pose_interp.ros._ext import tfmessage as _tfmessage

_ENDIAN = {b'\x00\x01': '<', b'\x00\x00': '>'}
_STAMP = {e: struct.Struct(e + 'iII') for e in '<>'}  # sec, nanosec, len(frame_id)
_UINT32 = {e: struct.Struct(e + 'I') for e in '<>'}
_SEVEN = {e: struct.Struct(e + '7d') for e in '<>'}
_COVARIANCE = {e: struct.Struct(e + '36d') for e in '<>'}
_HEADER = 4
_NS_PER_S = 1_000_000_000
# what a buffer this module cannot read raises (KeyError: another encapsulation)
_CANNOT_READ = (KeyError, IndexError, ValueError, struct.error)


class MalformedMessageError(PoseInterpError, ValueError):
    """Serialized bytes that are not a message of the subscribed type (no reader reads them)."""


def _deserialize(buf: bytes, msg_type: type):
    """``deserialize_message``, its refusal (rclpy's RMWError, a RuntimeError) as ours."""
    try:
        return deserialize_message(buf, msg_type)
    except Exception as err:  # rclpy raises RMWError (a RuntimeError) for what it cannot read
        raise MalformedMessageError(
            f'{len(buf)} bytes that are not a {msg_type.__name__}: '
            f'{str(err).splitlines()[0] if str(err) else type(err).__name__}') from err


def _string(buf: bytes, at: int, size: int) -> str:
    """The ``size`` bytes at ``at`` (NUL included) as text."""
    if size < 1 or buf[at + size - 1] != 0:
        raise ValueError('a CDR string must end with NUL')
    return buf[at:at + size - 1].decode()


def _align(offset: int, size: int) -> int:
    """``offset`` (from the buffer's start) moved to the next multiple of ``size`` of the body."""
    return _HEADER + ((offset - _HEADER + size - 1) & -size)


def _sample(buf: bytes, at: int, endian: str, child: bool):
    """The stamped pose whose header starts at ``at``; ``(sample, offset after it)``."""
    at = _align(at, 4)
    sec, nanosec, size = _STAMP[endian].unpack_from(buf, at)
    at += 12
    frame_id = _string(buf, at, size)
    at += size
    child_frame_id = None
    if child:
        at = _align(at, 4)
        (size,) = _UINT32[endian].unpack_from(buf, at)
        child_frame_id = _string(buf, at + 4, size)
        at += 4 + size
    at = _align(at, 8)
    px, py, pz, qx, qy, qz, qw = _SEVEN[endian].unpack_from(buf, at)
    sample = (sec * _NS_PER_S + nanosec, (px, py, pz), (qx, qy, qz, qw), frame_id,
              child_frame_id)
    return sample, at + 56


def _read(buf: bytes, child: bool):
    return (*_sample(buf, _HEADER, _ENDIAN[buf[:2]], child)[0], None)


def _read_with_covariance(buf: bytes, child: bool):
    endian = _ENDIAN[buf[:2]]
    sample, at = _sample(buf, _HEADER, endian, child)
    return (*sample, _COVARIANCE[endian].unpack_from(buf, at))


def raw_reader(msg_type: type, reader: Callable, child: bool,
               covariance: bool = False) -> Callable:
    """
    A reader of ``msg_type`` that takes the serialized bytes (or, as well, a message object).

    Parameters
    ----------
    msg_type : type
        The message class, for the slow way.
    reader : callable
        The object reader of :mod:`pose_interp.ros.conversions` (``read_pose_stamped``...).
    child : bool
        The type has a ``child_frame_id`` string after its header (Odometry, TransformStamped).
    covariance : bool
        The pose is followed by its covariance (PoseWithCovarianceStamped, Odometry).

    Returns
    -------
    callable
        ``msg -> (t_ns, p, q, frame_id, child_frame_id, covariance)``, as ``reader``.
    """
    fast = _read_with_covariance if covariance else _read

    def read(msg):
        if not isinstance(msg, bytes):
            return reader(msg)
        try:
            return fast(msg, child)
        except _CANNOT_READ:
            return reader(_deserialize(msg, msg_type))
    return read


def read_tf_message(msg) -> list:
    """
    The transforms of a ``tf2_msgs/TFMessage``, serialized or as an object.

    Returns
    -------
    list of tuple
        ``(t_ns, p, q, frame_id, child_frame_id)`` per transform, in the message's order.

    Raises
    ------
    MalformedMessageError
        Bytes that are not a TFMessage.
    """
    if not isinstance(msg, bytes):
        return [conv.read_transform_stamped(tf) for tf in msg.transforms]
    try:
        endian = _ENDIAN[msg[:2]]
        (count,) = _UINT32[endian].unpack_from(msg, _HEADER)
        at = _HEADER + 4
        out = []
        for _ in range(count):
            sample, at = _sample(msg, at, endian, True)
            out.append(sample)
        return out
    except _CANNOT_READ:
        return read_tf_message(_deserialize(msg, conv.tf_message_type()))


class TfMessageReader:
    """
    The transforms of one ``tf2_msgs/TFMessage``, handed out a step at a time.

    A message can hold thousands of transforms (anyone may publish ``/tf``): the compiled
    reader (``ros/_ext/tfmessage.c``) first checks the whole buffer, building nothing (about
    20 us for 4000 transforms), then builds each step's tuples when asked, so no step holds the
    GIL for long and a message is taken whole or not at all. Bytes it cannot read go through
    :func:`read_tf_message` (rclpy), as every other type's do; a message object is read at
    once.

    Attributes
    ----------
    count : int
        The message's transforms.

    Raises
    ------
    MalformedMessageError
        Bytes that are not a TFMessage (from the constructor: nothing was taken).
    """

    __slots__ = ('count', '_buf', '_at', '_list', '_done')

    def __init__(self, msg) -> None:
        self._buf = None
        self._list: list = []
        self._done = 0
        if isinstance(msg, bytes):
            try:
                self.count = _tfmessage.count(msg)
                self._buf, self._at = msg, _HEADER + 4
                return
            except ValueError:
                pass
        self._list = read_tf_message(msg)
        self.count = len(self._list)

    def take(self, k: int) -> list:
        """The next ``k`` transforms (fewer at the end), as :func:`read_tf_message` gives them."""
        if self._buf is not None:
            out, self._at = _tfmessage.read(self._buf, self._at, min(k, self.count - self._done))
        else:
            out = self._list[self._done:self._done + k]
        self._done += len(out)
        return out

    @property
    def left(self) -> int:
        """Transforms not taken yet."""
        return self.count - self._done


#: ``type`` parameter -> (message class, reader of its serialized bytes), as
#: ``conversions.MESSAGE_TYPES``; PoseWithCovarianceStamped and Odometry start their
#: ``PoseWithCovariance`` with the pose, so the same seven doubles are read, then 36.
RAW_MESSAGE_TYPES: dict[str, tuple[type, Callable]] = {
    name: (msg_type, raw_reader(msg_type, reader, name in ('Odometry', 'TransformStamped'),
                                name in conv.COVARIANCE_TYPES))
    for name, (msg_type, reader) in conv.MESSAGE_TYPES.items()}
