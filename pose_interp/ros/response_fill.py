"""
A large GetPose answer written into its C message from arrays, a chunk at a time.

rclpy sends a response by converting the Python message into the C struct that rosidl
generates (the type's ``_CONVERT_FROM_PY``), walking one ``PoseStamped`` object after another
with the interpreter held: for 100k poses that is hundreds of milliseconds in which no other
thread of the node runs, so a one-stamp request waited behind it (issue 20: p99 1.69 s). Here
the answer's poses never become Python objects: :class:`PosesFill` gives ``send_response`` a
stand-in whose ``_CONVERT_FROM_PY`` converts the rest of the response with the type's own
function (with ``poses`` and ``twists`` empty), then sizes those sequences with the generated
``__Sequence__init`` functions and writes stamps, frames, positions and orientations into them
from numpy arrays, in chunks with a pause between, so the other threads get the interpreter.

The C layouts (``PoseStamped``: Time, String, 7 doubles; ``Twist``: 6 doubles) are checked at
start: a response written this way and one converted by the type's own function must read back
the same. Where they differ, or a library is missing, :meth:`PosesFill.for_type` gives None and
the service builds its poses as objects.
"""

from __future__ import annotations

import ctypes
import time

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

# the C structs, x86-64 and aarch64 alike (8-byte pointers and size_t)
_STRING = [('s_data', '<u8'), ('s_size', '<u8'), ('s_capacity', '<u8')]
POSE_STAMPED = np.dtype([('sec', '<i4'), ('nanosec', '<u4'), *_STRING, ('p', '<f8', (3,)),
                         ('q', '<f8', (4,))])
TWIST = np.dtype([('v', '<f8', (3,)), ('w', '<f8', (3,))])
# poses written between two pauses, and the pause (s): as the service loop's chunks
FILL_CHUNK = 2000
FILL_PAUSE_S = 0.0005
# the layout check: how far into the response struct its sequences may start
_SCAN_BYTES = 96


def _load(name: str):
    try:
        return ctypes.CDLL(name)
    except OSError:
        return None


class _Sequences:
    """The generated ``__Sequence__init`` / ``__fini`` of PoseStamped and Twist, and assign."""

    def __init__(self) -> None:
        geometry = _load('libgeometry_msgs__rosidl_generator_c.so')
        runtime = _load('librosidl_runtime_c.so')
        if geometry is None or runtime is None:
            raise OSError('the rosidl C libraries are not loadable')
        self.pose_init = geometry.geometry_msgs__msg__PoseStamped__Sequence__init
        self.pose_fini = geometry.geometry_msgs__msg__PoseStamped__Sequence__fini
        self.twist_init = geometry.geometry_msgs__msg__Twist__Sequence__init
        self.twist_fini = geometry.geometry_msgs__msg__Twist__Sequence__fini
        for init in (self.pose_init, self.twist_init):
            init.argtypes = [ctypes.c_void_p, ctypes.c_size_t]
            init.restype = ctypes.c_bool
        for fini in (self.pose_fini, self.twist_fini):
            fini.argtypes = [ctypes.c_void_p]
            fini.restype = None
        self.assign = runtime.rosidl_runtime_c__String__assign
        self.assign.argtypes = [ctypes.c_void_p, ctypes.c_char_p]
        self.assign.restype = ctypes.c_bool


def _array(ptr: int, dtype: np.dtype, n: int) -> np.ndarray:
    return np.frombuffer((ctypes.c_char * (dtype.itemsize * n)).from_address(ptr), dtype=dtype)


class PosesToFill:
    """
    A GetPose response to send: its other fields in ``light``, its poses as arrays.

    ``light`` is a real response (``poses`` and ``twists`` empty): the ledger and the loop read
    its ``success``; ``PosesFill`` writes the rest.
    """

    __slots__ = ('light', 'sec', 'nanosec', 'frame', 'p', 'q', 'v', 'w')

    def __init__(self, light, sec, nanosec, frame: str, p, q, v=None, w=None) -> None:
        self.light = light
        self.sec, self.nanosec, self.frame = sec, nanosec, frame
        self.p, self.q, self.v, self.w = p, q, v, w

    @property
    def success(self) -> bool:
        return self.light.success


class PosesFill:
    """
    Writes :class:`PosesToFill` into GetPose's C response for ``send_response``.

    Use :meth:`for_type`; :meth:`wrap` gives the object to hand to
    ``service_send_response``.
    """

    def __init__(self, response_type: type, poses_at: int, twists_at: int, seq: _Sequences
                 ) -> None:
        metaclass = type(response_type)
        real = type_function(metaclass, '_CONVERT_FROM_PY', CONVERT_FROM_PY)
        self._real = real
        self._seq = seq

        def convert(obj, ptr) -> bool:
            light = obj.light
            try:
                if not real(light, ptr):
                    return False
                self._write(obj, ptr + poses_at, ptr + twists_at)
                return True
            except Exception as err:  # never into C: a failed answer instead of wrong poses
                light.success = False
                light.message = f'internal error: the answer could not be written: {err!r}'
                light.status = []
                return bool(real(light, ptr))

        self._convert = CONVERT_FROM_PY(convert)
        self._view = type('PosesFillView', (PosesToFill,), {
            '__slots__': (),
            '_CREATE_ROS_MESSAGE': metaclass._CREATE_ROS_MESSAGE,
            '_DESTROY_ROS_MESSAGE': metaclass._DESTROY_ROS_MESSAGE,
            '_CONVERT_FROM_PY': capsule(self._convert),
        })

    def wrap(self, answer: PosesToFill) -> PosesToFill:
        """``answer`` as the stand-in that ``service_send_response`` converts this way."""
        return self._view(answer.light, answer.sec, answer.nanosec, answer.frame, answer.p,
                          answer.q, answer.v, answer.w)

    def _write(self, obj: PosesToFill, poses_ptr: int, twists_ptr: int) -> None:
        seq = self._seq
        n = len(obj.sec)
        seq.pose_fini(poses_ptr)
        if not seq.pose_init(poses_ptr, n):
            raise MemoryError(f'{n} poses')
        frame = obj.frame.encode()
        if n:
            data = ctypes.c_void_p.from_address(poses_ptr).value
            rows = _array(data, POSE_STAMPED, n)
            assign = seq.assign
            item = POSE_STAMPED.itemsize
            frame_at = POSE_STAMPED.fields['s_data'][1]
            for i0 in range(0, n, FILL_CHUNK):
                if i0:
                    time.sleep(FILL_PAUSE_S)  # the other threads' turn
                i1 = min(i0 + FILL_CHUNK, n)
                part = rows[i0:i1]
                part['sec'] = obj.sec[i0:i1]
                part['nanosec'] = obj.nanosec[i0:i1]
                part['p'] = obj.p[i0:i1]
                part['q'] = obj.q[i0:i1]
                at = data + i0 * item + frame_at
                for _ in range(i1 - i0):  # each frame its own string: the fini frees each
                    if not assign(at, frame):
                        raise MemoryError('a frame_id')
                    at += item
        if obj.v is not None:
            seq.twist_fini(twists_ptr)
            if not seq.twist_init(twists_ptr, n):
                raise MemoryError(f'{n} twists')
            if n:
                twists = _array(ctypes.c_void_p.from_address(twists_ptr).value, TWIST, n)
                twists['v'] = obj.v
                twists['w'] = obj.w

    @classmethod
    def for_type(cls, response_type: type) -> PosesFill | None:
        """The fill for GetPose's response, or None where the layout is not the expected one."""
        try:
            return cls._checked(response_type)
        except Exception:  # another rosidl: poses built as objects
            return None

    @classmethod
    def _checked(cls, response_type: type) -> PosesFill | None:
        from builtin_interfaces.msg import Time
        from geometry_msgs.msg import Twist

        from pose_interp.ros import conversions as conv
        metaclass = type(response_type)
        if getattr(metaclass, '_CONVERT_TO_PY', None) is None:
            response_type.__import_type_support__()
        create = type_function(metaclass, '_CREATE_ROS_MESSAGE', CREATE)
        destroy = type_function(metaclass, '_DESTROY_ROS_MESSAGE', DESTROY)
        real_from = type_function(metaclass, '_CONVERT_FROM_PY', CONVERT_FROM_PY)
        to_py = type_function(metaclass, '_CONVERT_TO_PY', CONVERT_TO_PY)
        n = 3
        rng = np.random.default_rng(7)
        p, q = rng.normal(size=(n, 3)), rng.normal(size=(n, 4))
        v, w = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
        sec, nanosec = np.array([5, 6, 7]), np.array([1, 2, 999_999_999])
        full = response_type(success=True, message='m', status=[0, 1, 2])
        full.poses = [conv.pose_stamped_row(Time(sec=int(s), nanosec=int(ns)), 'frame',
                                            tuple(p[i]), tuple(q[i]))
                      for i, (s, ns) in enumerate(zip(sec, nanosec))]
        full.twists = [Twist() for _ in range(n)]
        for i, tw in enumerate(full.twists):
            tw.linear.x, tw.linear.y, tw.linear.z = v[i].tolist()
            tw.angular.x, tw.angular.y, tw.angular.z = w[i].tolist()
        # where the two sequences start: a pointer then the count, pointing at known values
        ptr = create()
        try:
            if not real_from(full, ptr):
                return None
            poses_at = twists_at = None
            for at in range(0, _SCAN_BYTES, SIZE_T):
                size = ctypes.c_size_t.from_address(ptr + at + SIZE_T).value
                data = ctypes.c_void_p.from_address(ptr + at).value
                if size != n or data is None or data < FIRST_POINTER:
                    continue
                if np.array_equal(_array(data, POSE_STAMPED, n)['p'], p):
                    poses_at = at
                elif np.array_equal(_array(data, TWIST, n)['w'], w):
                    twists_at = at
        finally:
            destroy(ptr)
        if poses_at is None or twists_at is None:
            return None
        fill = cls(response_type, poses_at, twists_at, _Sequences())
        light = response_type(success=True, message='m', status=[0, 1, 2])
        obj = fill.wrap(PosesToFill(light, sec, nanosec, 'frame', p, q, v, w))
        ptr = create()
        try:
            if not fill._convert(obj, ptr):
                return None
            back = to_py(ptr)
        finally:
            destroy(ptr)
        return fill if back == full else None
