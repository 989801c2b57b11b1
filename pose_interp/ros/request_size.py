"""
A GetPose request's stamps read from its C message, counted before any Python object is built.

rclpy takes a request in two steps: the middleware deserialises it into the C struct that
rosidl generates, then the type's ``_CONVERT_TO_PY`` turns every field into Python objects. For
a ``builtin_interfaces/Time[]`` of 1M stamps the second step is 1M ``Time`` objects: 2.7 s with
the interpreter held and +136 MiB (issue 20) before the node could even see that the request
was over ``max_stamps``. rmw has no serialized take for services, so the count cannot come from
the bytes as the samples' does (:mod:`pose_interp.ros.cdr`); it comes from the C struct instead.

:class:`StampsFirst` is what the service loop hands ``service_take_request`` in place of the
request class: the same create and destroy functions, and a ``_CONVERT_TO_PY`` of its own that
reads the stamps sequence's size, copies the stamps into one numpy array when they are within
``max_stamps`` (never one object per stamp), and converts the rest of the request with the
type's own function while that sequence shows as empty. The answer is a :class:`TakenStamps`.

The struct layout is checked at start on a request built by the type's own functions (an
offset of a sequence that holds a known count and known stamps); where it differs (another
rosidl, another field order) ``StampsFirst.for_type`` gives None and the loop takes requests as
rclpy does.
"""

from __future__ import annotations

import ctypes
from typing import Callable

import numpy as np

from pose_interp.ros.rosidl_c import (
    CONVERT_FROM_PY,
    CONVERT_TO_PY,
    CREATE,
    DESTROY,
    FIRST_POINTER,
    SIZE_T,
    capsule,
    type_function,
)

_NS_PER_S = 1_000_000_000
# a Time is {int32 sec, uint32 nanosec}
_TIME = np.dtype([('sec', '<i4'), ('nanosec', '<u4')])
# counts used by the layout check (any two distinct, small, non-zero sizes)
_CHECK_COUNTS = (3, 7)
# where the check looks for the sequence: GetPose.Request is two strings, the sequence and two
# bools (about 80 bytes); a sequence header that starts here ends inside the struct
_SCAN_BYTES = 64


class TakenStamps:
    """
    A request taken by :class:`StampsFirst`: its other fields, and its stamps as arrays.

    Attributes
    ----------
    request : message
        The request with an empty ``stamps`` (its other fields as rclpy converts them).
    count : int
        How many stamps the request holds.
    sec, nanosec : numpy.ndarray or None
        The stamps' fields (``int64``), or None when ``count`` was over the bound (never built).
    """

    __slots__ = ('request', 'count', 'sec', 'nanosec')

    def __init__(self, request, count: int, sec, nanosec) -> None:
        self.request = request
        self.count = count
        self.sec = sec
        self.nanosec = nanosec

    def t_ns(self) -> np.ndarray:
        """The stamps in int nanoseconds (as ``conversions.stamps_to_ns``)."""
        return self.sec * _NS_PER_S + self.nanosec

    def __getattr__(self, name):
        return getattr(self.request, name)


def _stamps_offset(metaclass, request_type: type, field: str) -> int | None:
    """The byte offset of ``field``'s sequence in the C struct, checked on two requests."""
    create = type_function(metaclass, '_CREATE_ROS_MESSAGE', CREATE)
    destroy = type_function(metaclass, '_DESTROY_ROS_MESSAGE', DESTROY)
    from_py = type_function(metaclass, '_CONVERT_FROM_PY', CONVERT_FROM_PY)
    from builtin_interfaces.msg import Time
    found = None
    for count in _CHECK_COUNTS:
        msg = request_type()
        setattr(msg, field, [Time(sec=i + 11, nanosec=i + 5) for i in range(count)])
        ptr = create()
        if not ptr:
            return None
        try:
            if not from_py(msg, ptr):
                return None
            # the sequence is where a pointer to exactly these stamps is followed by the count
            offsets = []
            for at in range(0, _SCAN_BYTES, SIZE_T):
                size = ctypes.c_size_t.from_address(ptr + at + SIZE_T).value
                data = ctypes.c_void_p.from_address(ptr + at).value
                # a size followed by its capacity looks like a sequence at the size's offset:
                # only a pointer (beyond the first pages, never mapped) is read through
                if size != count or data is None or data < FIRST_POINTER:
                    continue
                stamps = np.frombuffer((ctypes.c_char * (8 * count)).from_address(data),
                                       dtype=_TIME)
                if (stamps['sec'].tolist() == [i + 11 for i in range(count)]
                        and stamps['nanosec'].tolist() == [i + 5 for i in range(count)]):
                    offsets.append(at)
            if len(offsets) != 1 or found not in (None, offsets[0]):
                return None
            found = offsets[0]
        finally:
            destroy(ptr)
    return found


class StampsFirst:
    """
    Stands for a request class in ``service_take_request``: reads the stamps' count first.

    Parameters
    ----------
    request_type : type
        The request class (GetPose.Request).
    field : str
        Its ``builtin_interfaces/Time[]`` field.
    offset : int
        That sequence's byte offset in the C struct (see :meth:`for_type`).
    limit : callable
        ``limit() -> int``: the most stamps a request may hold (``max_stamps``, read per take).
    """

    def __init__(self, request_type: type, field: str, offset: int,
                 limit: Callable[[], int]) -> None:
        metaclass = type(request_type)
        real = type_function(metaclass, '_CONVERT_TO_PY', CONVERT_TO_PY)
        size_at = offset + SIZE_T

        def convert(ptr):
            try:
                size_field = ctypes.c_size_t.from_address(ptr + size_at)
                count = size_field.value
                sec = nanosec = None
                if count <= limit():
                    data = ctypes.c_void_p.from_address(ptr + offset).value
                    if count:
                        raw = np.frombuffer((ctypes.c_char * (8 * count)).from_address(data),
                                            dtype=_TIME)
                        sec = raw['sec'].astype(np.int64)
                        nanosec = raw['nanosec'].astype(np.int64)
                    else:
                        sec = nanosec = np.zeros(0, dtype=np.int64)
                size_field.value = 0  # the rest converted as rclpy does, the stamps left out
                try:
                    rest = real(ptr)
                finally:
                    size_field.value = count  # the struct's own destroy frees its stamps
                return TakenStamps(rest, count, sec, nanosec)
            except Exception:  # never into C: the type's own conversion instead
                return real(ptr)

        #: the same conversion, to call from Python (ros/rcl_direct.py takes that way)
        self.convert_to_py = convert
        self._convert = CONVERT_TO_PY(convert)  # kept alive as long as the capsule is used
        # what rclpy reads from ``type(obj)``: a class of this one object's own
        self.__class__ = type('StampsFirstView', (StampsFirst,), {
            '_CREATE_ROS_MESSAGE': metaclass._CREATE_ROS_MESSAGE,
            '_DESTROY_ROS_MESSAGE': metaclass._DESTROY_ROS_MESSAGE,
            '_CONVERT_TO_PY': capsule(self._convert),
        })

    @classmethod
    def for_type(cls, request_type: type, field: str, limit: Callable[[], int]
                 ) -> StampsFirst | None:
        """A view of ``request_type``, or None where its C layout is not the expected one."""
        try:
            metaclass = type(request_type)
            if getattr(metaclass, '_CONVERT_TO_PY', None) is None:
                request_type.__import_type_support__()
            offset = _stamps_offset(metaclass, request_type, field)
        except Exception:  # another rosidl: the loop takes requests as rclpy does
            return None
        if offset is None:
            return None
        return cls(request_type, field, offset, limit)
