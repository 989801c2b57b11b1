"""QoS profiles by name, spelled out (as tf2_ros does) rather than left to defaults."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from pose_interp.core.errors import ConfigError

# tf2_ros listens to /tf with depth 100 and to /tf_static transient-local with depth 100.
TF_DEPTH = 100
TF_STATIC_DEPTH = 100
# Outputs (poses, twists, /diagnostics): keep-last depth.
PUBLISHER_DEPTH = 10
# The services' request queue. rclpy's default for services keeps 10: an 11th request that
# arrives before the first is taken (a burst from several cameras' clients) is dropped by DDS
# and its client waits for ever, with an executor as with the node's loop
# (test_node_process.py's burst test sends more than 10 at once).
SERVICE_DEPTH = 100

_RELIABILITY = {
    'reliable': ReliabilityPolicy.RELIABLE,
    'best_effort': ReliabilityPolicy.BEST_EFFORT,
}


def qos_profile(name: str, depth: int) -> QoSProfile:
    """
    A keep-last, volatile profile with the named reliability.

    Parameters
    ----------
    name : {'reliable', 'best_effort'}
    depth : int
        History depth, >= 1.

    Raises
    ------
    ConfigError
        For an unknown name or a depth below 1.
    """
    if name not in _RELIABILITY:
        raise ConfigError(f'unknown QoS name {name!r}; expected one of {", ".join(_RELIABILITY)}')
    if int(depth) < 1:
        raise ConfigError(f'QoS depth must be >= 1, got {depth!r}')
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=_RELIABILITY[name], durability=DurabilityPolicy.VOLATILE)


def tf_profile(depth: int = TF_DEPTH) -> QoSProfile:
    """``/tf``: reliable, volatile, depth 100 by default (tf2_ros's listener profile)."""
    return qos_profile('reliable', depth)


def tf_static_profile() -> QoSProfile:
    """``/tf_static``: reliable, transient local, so late joiners get the static transforms."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=TF_STATIC_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def publisher_profile(depth: int = PUBLISHER_DEPTH) -> QoSProfile:
    """Outputs: reliable, volatile, keep-last ``depth``."""
    return qos_profile('reliable', depth)


def service_profile(depth: int = SERVICE_DEPTH) -> QoSProfile:
    """Services and their clients: rclpy's default (reliable, volatile) with a deeper queue."""
    return qos_profile('reliable', depth)
