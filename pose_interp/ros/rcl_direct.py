"""
A service's take and send through librcl, with the interpreter let go while rcl works.

rclpy's ``service_take_request`` and ``service_send_response`` hold the interpreter for all of
their work, serializing and writing the answer included: for a 100k-pose GetPose answer
(8 MB) that is tens of milliseconds in which no other thread of the node runs. Called through
ctypes, ``rcl_take_request_with_info`` and ``rcl_send_response`` run with it let go (ctypes
releases it around a foreign call), while the conversions between Python and the C message
still use the type's own functions (or the node's: ``request_size``, ``response_fill``).

The take also gives the request's whole header, the client's writer GUID with its sequence
number, which rclpy's does not: the requests that DDS dropped are then counted per client,
exactly (``requests.ServiceCounts``).

The structs are those of Jazzy's ``rmw/types.h`` (``RMW_GID_STORAGE_SIZE`` 16). Where librcl
cannot be loaded, :meth:`DirectService.for_service` gives None and the loop uses rclpy's calls.
"""

from __future__ import annotations

import ctypes

from pose_interp.core.errors import PoseInterpError
from pose_interp.ros.rosidl_c import (
    CONVERT_FROM_PY,
    CONVERT_TO_PY,
    CREATE,
    DESTROY,
    type_function,
)

_GID_STORAGE_SIZE = 16
_RET_OK = 0
_RET_SERVICE_TAKE_FAILED = 601


class RequestId(ctypes.Structure):
    """``rmw_request_id_t``."""

    _fields_ = [('writer_guid', ctypes.c_uint8 * _GID_STORAGE_SIZE),
                ('sequence_number', ctypes.c_int64)]


class ServiceInfo(ctypes.Structure):
    """``rmw_service_info_t``."""

    _fields_ = [('source_timestamp', ctypes.c_int64), ('received_timestamp', ctypes.c_int64),
                ('request_id', RequestId)]

    @property
    def client(self) -> bytes:
        """The client's writer GUID."""
        return bytes(self.request_id.writer_guid)


_RCL = None


def _rcl():
    global _RCL
    if _RCL is None:
        lib = ctypes.CDLL('librcl.so')
        take = lib.rcl_take_request_with_info
        take.argtypes = [ctypes.c_void_p, ctypes.POINTER(ServiceInfo), ctypes.c_void_p]
        take.restype = ctypes.c_int
        send = lib.rcl_send_response
        send.argtypes = [ctypes.c_void_p, ctypes.POINTER(RequestId), ctypes.c_void_p]
        send.restype = ctypes.c_int
        _RCL = (take, send)
    return _RCL


class RclError(PoseInterpError, RuntimeError):
    """An rcl call that failed (its return code in the message)."""


class DirectService:
    """
    Take requests of ``srv`` and send its responses through librcl.

    Parameters
    ----------
    srv : rclpy.service.Service
    to_py : callable
        ``to_py(ptr) -> request``: the C request to Python (the type's own, or StampsFirst's).
    """

    def __init__(self, srv, to_py) -> None:
        self._srv = srv
        self._take_fn, self._send_fn = _rcl()
        request_meta = type(srv.srv_type.Request)
        self._create_request = type_function(request_meta, '_CREATE_ROS_MESSAGE', CREATE)
        self._destroy_request = type_function(request_meta, '_DESTROY_ROS_MESSAGE', DESTROY)
        self._to_py = to_py
        response_meta = type(srv.srv_type.Response)
        self._create_response = type_function(response_meta, '_CREATE_ROS_MESSAGE', CREATE)
        self._destroy_response = type_function(response_meta, '_DESTROY_ROS_MESSAGE', DESTROY)
        self._from_py: dict[type, object] = {}

    @classmethod
    def for_service(cls, srv, take_type) -> DirectService | None:
        """The direct calls for ``srv``, taking as ``take_type`` does; None when unavailable."""
        try:
            request_type = srv.srv_type.Request
            for t in (request_type, srv.srv_type.Response):
                if getattr(type(t), '_CREATE_ROS_MESSAGE', None) is None:
                    t.__import_type_support__()
            to_py = getattr(take_type, 'convert_to_py', None)
            if to_py is None:
                to_py = type_function(type(request_type), '_CONVERT_TO_PY', CONVERT_TO_PY)
            return cls(srv, to_py)
        except (OSError, AttributeError, TypeError):
            return None

    def take(self):
        """``(request, ServiceInfo)``, or None when the service holds no request."""
        return self._take(convert=True)

    def discard(self) -> ServiceInfo | None:
        """Take one request and drop it unconverted: its header, or None when none is held."""
        return self._take(convert=False)

    def _take(self, convert: bool):
        info = ServiceInfo()
        ptr = self._create_request()
        if not ptr:
            raise MemoryError('a request')
        try:
            with self._srv.handle:
                ret = self._take_fn(self._srv.handle.pointer, ctypes.byref(info), ptr)
            if ret == _RET_SERVICE_TAKE_FAILED:
                return None
            if ret != _RET_OK:
                raise RclError(f'rcl_take_request_with_info returned {ret}')
            return (self._to_py(ptr), info) if convert else info
        finally:
            self._destroy_request(ptr)

    def send(self, response, info: ServiceInfo) -> None:
        """Send ``response`` (a message, or a stand-in with its own conversion) for ``info``."""
        kind = type(response)
        from_py = self._from_py.get(kind)
        if from_py is None:
            from_py = type_function(kind, '_CONVERT_FROM_PY', CONVERT_FROM_PY)
            self._from_py[kind] = from_py
        ptr = self._create_response()
        if not ptr:
            raise MemoryError('a response')
        try:
            if not from_py(response, ptr):
                raise RclError(f'the {kind.__name__} could not be converted')
            with self._srv.handle:
                # serializing and writing run here, with the interpreter let go
                ret = self._send_fn(self._srv.handle.pointer, ctypes.byref(info.request_id), ptr)
            if ret != _RET_OK:
                raise RclError(f'rcl_send_response returned {ret}')
        finally:
            self._destroy_response(ptr)
