"""
Registry of interpolation methods: ``method=`` names mapped to their ``Segment`` classes.

Each entry is a dotted path (``module:Class`` inside this package) imported on first use, so a
method module is only loaded when it is asked for, and adding one needs no edit elsewhere than
``METHODS``. ``segment_class(name)`` is the one way in; an unknown name raises ``ConfigError``
listing the known ones.
"""

from __future__ import annotations

import importlib

from pose_interp.core.errors import ConfigError

#: method name -> ``'module:Class'`` within ``pose_interp.core.methods``.
METHODS = {
    'linear': 'linear:LinearSegment',
    'spline': 'interpolating:InterpolatingSplineSegment',
    'shoemake': 'shoemake:ShoemakeSegment',
    'cumulative': 'cumulative:CumulativeSegment',
    'kernel-cubic': 'kernel:KernelCubicSegment',
    'kernel-quartic': 'kernel:KernelQuarticSegment',
    'smoothing': 'smoothing:SmoothingSegment',
    'se3': 'se3:SE3Segment',
    'gp': 'gp:GPSegment',
}

#: The method used when none is given.
DEFAULT_METHOD = 'spline'

_CACHE: dict[str, type] = {}


def known_methods() -> tuple[str, ...]:
    """Names accepted by ``method=``, in registry order."""
    return tuple(METHODS)


def segment_class(name: str) -> type:
    """
    The ``Segment`` class of a method.

    Parameters
    ----------
    name : str
        A key of ``METHODS``.

    Returns
    -------
    type
        The class, imported on first use.

    Raises
    ------
    ConfigError
        If the name is unknown, or its module cannot be imported (the message says which).
    """
    cls = _CACHE.get(name)
    if cls is not None:
        return cls
    if not isinstance(name, str) or name not in METHODS:
        raise ConfigError(
            f'unknown interpolation method {name!r}; known methods: {", ".join(METHODS)}')
    module_name, _, class_name = METHODS[name].partition(':')
    try:
        module = importlib.import_module(f'{__name__}.{module_name}')
        cls = getattr(module, class_name)
    except (ImportError, AttributeError) as err:
        raise ConfigError(
            f'interpolation method {name!r} is not available '
            f'({__name__}.{module_name}:{class_name}: {err})') from err
    _CACHE[name] = cls
    return cls
