"""
The rosidl C functions of a message type, callable from Python (ctypes).

A generated message class keeps four capsules on its metaclass: ``_CREATE_ROS_MESSAGE``,
``_DESTROY_ROS_MESSAGE``, ``_CONVERT_FROM_PY`` and ``_CONVERT_TO_PY``, the functions rclpy calls
to make a C message, free it, and convert between it and the Python message. The node's service
loop calls them itself where it takes or writes part of a message its own way
(``request_size``, ``response_fill``, ``rcl_direct``); these are their prototypes.
"""

from __future__ import annotations

import ctypes

CONVERT_TO_PY = ctypes.PYFUNCTYPE(ctypes.py_object, ctypes.c_void_p)
CONVERT_FROM_PY = ctypes.PYFUNCTYPE(ctypes.c_bool, ctypes.py_object, ctypes.c_void_p)
CREATE = ctypes.PYFUNCTYPE(ctypes.c_void_p)
DESTROY = ctypes.PYFUNCTYPE(None, ctypes.c_void_p)
#: rosidl_runtime_c sequences are {data pointer, size, capacity}
SIZE_T = ctypes.sizeof(ctypes.c_size_t)
#: a value below this is never a pointer (the first pages are never mapped): a layout check
#: reads through nothing smaller
FIRST_POINTER = 1 << 16

_capsule_pointer = ctypes.pythonapi.PyCapsule_GetPointer
_capsule_pointer.restype = ctypes.c_void_p
_capsule_pointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
_capsule_new = ctypes.pythonapi.PyCapsule_New
_capsule_new.restype = ctypes.py_object
_capsule_new.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_void_p]


def type_function(holder, name: str, prototype):
    """The C function in ``holder``'s capsule ``name`` (a metaclass, a class), as ``prototype``."""
    return prototype(_capsule_pointer(getattr(holder, name), None))


def capsule(function) -> object:
    """A capsule holding ``function`` (a ctypes callback), as the generated ones are made."""
    return _capsule_new(ctypes.cast(function, ctypes.c_void_p), None, None)
