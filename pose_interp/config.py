"""
The one configuration of pose_interp: frozen dataclasses, their validation and their defaults.

Every default lives here, once. The node declares its ROS parameters from these dataclasses
(:func:`parameter_specs` gives name, type, default, range and description of each), the offline
tool builds the same objects from the same parameter file (:func:`load_parameter_file`), and
``config/pose_interp.yaml`` uses the same names.

Parameter names (flat, as ROS sees them):

- ``sources`` (string array) names the sources; per source ``N``: ``N.topic``, ``N.type``,
  ``N.parent_frame``, ``N.child_frame``, ``N.method``, ``N.window_s``, ``N.max_gap_s``,
  ``N.bridge_gap_s``,
  ``N.extrapolation``, ``N.max_extrapolation_s``, ``N.qos``, ``N.qos_depth``,
  ``N.knot_spacing_r_s``, ``N.knot_spacing_p_s``, ``N.order``, ``N.time_offset_s``,
  ``N.gp_noise``, ``N.gp_qc`` (double arrays: two values or empty).
- ``outputs`` (string array) names the rate outputs; per output ``O``: ``O.source``,
  ``O.rate_hz``, ``O.delay_s``, ``O.topic``, ``O.frame_id``, ``O.method``, ``O.publish_twist``,
  ``O.twist_topic``, ``O.publish_tf``, ``O.tf_child_frame``, ``O.publish_covariance``,
  ``O.covariance_topic``.
- ``triggers`` (string array) names the trigger outputs; per trigger ``T``: ``T.source``,
  ``T.topic``, ``T.type``, ``T.output_topic``, ``T.method``, ``T.queue_size``, ``T.max_wait_s``,
  ``T.qos``, ``T.qos_depth``, ``T.publish_covariance``, ``T.covariance_topic``.
- Node level: ``max_stamps``, ``diagnostics_rate_hz``, ``stale_after_s``, ``warn_throttle_s``,
  ``tf_method``, ``tf_edge_methods``, ``tf_max_frames``, ``tf_max_new_frames_per_message``,
  ``tf_forget_after_s``.

ROS parameters cannot hold ``None``: an optional float (``max_gap_s``, ``bridge_gap_s``, the
knot spacings) is
``0.0`` in a parameter file, meaning "automatic" (the core's own default).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
import difflib
import math
from pathlib import Path
import re
from typing import Any, Callable, Iterable, Mapping

from pose_interp.core.errors import ConfigError
from pose_interp.core.frames import parse_edge_methods
from pose_interp.core.methods import DEFAULT_METHOD, known_methods
from pose_interp.core.methods.cumulative import DEFAULT_CUMULATIVE_ORDER
from pose_interp.core.spline import (
    DEFAULT_BRIDGE_TEXT,
    DEFAULT_EXTRAPOLATION,
    DEFAULT_GAP_TEXT,
    DEFAULT_MAX_EXTRAPOLATION_S,
    EXTRAPOLATION_POLICIES,
)
from pose_interp.time_policy import DEFAULT_MAX_AHEAD_S, DEFAULT_MAX_POSITION_M

SOURCE_TYPES = ('PoseStamped', 'PoseWithCovarianceStamped', 'Odometry', 'TransformStamped', 'TF',
                'chain')
# Sources that are views of a frame chain (pose_interp.frame_views), not a topic of their own.
VIEW_SOURCE_TYPES = ('TF', 'chain')
# The core's method registry names them; not a second list.
METHODS = known_methods()
# The core's policies and defaults, imported: the core is their one home.
EXTRAPOLATIONS = EXTRAPOLATION_POLICIES
QOS_NAMES = ('reliable', 'best_effort')
TRIGGER_TYPES = ('Header', 'Image', 'CameraInfo', 'PointCloud2', 'Imu')

# Parameter kinds, as the node maps them onto rcl_interfaces ParameterType.
KIND_STRING = 'string'
KIND_DOUBLE = 'double'
KIND_INTEGER = 'integer'
KIND_BOOL = 'bool'
KIND_STRING_ARRAY = 'string_array'
KIND_DOUBLE_ARRAY = 'double_array'

# Upper bounds that keep a typo from allocating the machine away.
MAX_QUEUE_DEPTH = 100000
MAX_WINDOW_S = 86400.0
MAX_RATE_HZ = 10000.0
# Hard limits of the parameters that bound a request (any participant can set parameters):
# a 1M-stamp get_poses answers in about 1.5 s with 150 MiB in flight, while at 10M (the former
# limit) one took 13.9 s and left the node at 1.3 GiB (issue 20).
MAX_STAMPS_LIMIT = 1_000_000
MAX_TF_FRAMES = 20000
# A get_pose request is refused when its evaluation takes longer (seconds): the lock is let go
# between chunks anyway, so this bounds the service thread's time, not the samples' wait.
DEFAULT_MAX_REQUEST_S = 5.0
MAX_REQUEST_S_LIMIT = 60.0
# A source's time offset stays within this, so that shifted stamps still fit a ROS Time (int32
# seconds) and int64 nanoseconds; it spans a boot clock against the epoch.
MAX_TIME_OFFSET_S = 2.0e9

DEFAULT_NODE_NAME = 'pose_interp'

# A ROS 2 topic name: tokens of letters, digits and underscores that do not start with a digit,
# joined by '/', optionally absolute ('/') or private ('~/'); no '__', no trailing '/'.
# Substitutions ('{node}') are not accepted. Checked here so that a bad name is a ConfigError
# naming the parameter, not rclpy's InvalidTopicNameException at subscription time.
_TOPIC_TOKEN = r'[A-Za-z_][A-Za-z0-9_]*'
_TOPIC_NAME_RE = re.compile(
    rf'^(~(/{_TOPIC_TOKEN})*|/?{_TOPIC_TOKEN}(/{_TOPIC_TOKEN})*)$')


def _meta(kind: str, description: str, *, choices: tuple[str, ...] | None = None,
          min_value: float | None = None, max_value: float | None = None,
          min_exclusive: bool = False, optional: bool = False,
          parameter: bool = True) -> dict[str, Any]:
    """Metadata of one dataclass field: what its ROS parameter looks like."""
    return {
        'kind': kind, 'description': description, 'choices': choices,
        'min_value': min_value, 'max_value': max_value, 'min_exclusive': min_exclusive,
        'optional': optional, 'parameter': parameter,
    }


@dataclass(frozen=True)
class SourceConfig:
    """
    One pose source: a topic, its message type, its frames and its interpolation policy.

    Attributes
    ----------
    name : str
        The source's name, used in service requests and parameter names.
    topic : str
        Topic to subscribe to (``TF`` sources default to ``/tf`` plus ``/tf_static``; ``chain``
        sources have none).
    type : str
        One of :data:`SOURCE_TYPES`.
    parent_frame, child_frame : str
        For ``TF`` and ``chain`` the two frames to connect (both required): the source is the
        pose of ``child_frame`` in ``parent_frame`` through the tree; for the other types the
        frame ids to expect (empty: take the first sample's and then hold to them), and with
        both set the source is an edge that ``chain`` sources can follow.
    method : str
        Interpolation method (one of :data:`METHODS`). ``TF`` and ``chain`` sources interpolate
        each edge with its own method (``NodeConfig.tf_method``), so theirs must stay the
        default.
    window_s : float
        Samples older than this behind the newest are dropped.
    max_gap_s : float or None
        A bracket longer than this is IN_GAP; ``None``: the core's default.
    bridge_gap_s : float or None
        A shorter bracket longer than this is bridged by lerp + slerp; ``None``: the core's
        default (``core.spline.DEFAULT_BRIDGE_FACTOR`` times the median spacing);
        ``>= max_gap_s``: never.
    extrapolation : str
        ``none`` | ``hold`` | ``linear``.
    max_extrapolation_s : float
        How far beyond the data ``hold`` and ``linear`` may go.
    qos : str
        ``reliable`` | ``best_effort``.
    qos_depth : int
        Subscription queue depth.
    knot_spacing_r_s, knot_spacing_p_s : float or None
        Knot spacings of the ``smoothing`` method; ``None``: chosen from the data.
    order : int
        Order of the ``cumulative`` method (3 to 5).
    gp_noise, gp_qc : tuple of float
        The ``gp`` method's measurement noise ``(sigma_p_m, sigma_r_rad)`` and prior densities
        ``(qc_p, qc_r)``; empty: estimated from the data (``core/methods/gp.py``).
    time_offset_s : float
        Added to every sample's stamp to put it on the node's clock: the sample's stamp +
        ``time_offset_s`` = the node's time (the sign of ``pose-interp offset``'s
        ``offset_s``, with this source as OTHER and the node's clock as REF).
    """

    name: str = field(metadata=_meta(KIND_STRING, 'source name', parameter=False))
    topic: str = field(default='', metadata=_meta(
        KIND_STRING, 'topic to subscribe to (TF sources: empty means /tf and /tf_static)'))
    type: str = field(default='PoseStamped', metadata=_meta(
        KIND_STRING, 'message type of the topic', choices=SOURCE_TYPES))
    parent_frame: str = field(default='', metadata=_meta(
        KIND_STRING, 'TF/chain: the frame the pose is in; others: expected header.frame_id '
        "(empty: the first sample's; needed to join a chain)"))
    child_frame: str = field(default='', metadata=_meta(
        KIND_STRING, 'TF/chain: the frame whose pose it is; others: expected child_frame_id '
        "(empty: the first sample's; needed to join a chain)"))
    method: str = field(default=DEFAULT_METHOD, metadata=_meta(
        KIND_STRING, 'interpolation method', choices=METHODS))
    window_s: float = field(default=30.0, metadata=_meta(
        KIND_DOUBLE, 'seconds of samples kept behind the newest', min_value=0.0,
        min_exclusive=True, max_value=MAX_WINDOW_S))
    max_gap_s: float | None = field(default=None, metadata=_meta(
        KIND_DOUBLE, f'a bracket longer than this is IN_GAP (0: {DEFAULT_GAP_TEXT})',
        min_value=0.0, min_exclusive=True, optional=True))
    bridge_gap_s: float | None = field(default=None, metadata=_meta(
        KIND_DOUBLE, 'a shorter bracket longer than this is bridged by lerp+slerp '
        f'(0: {DEFAULT_BRIDGE_TEXT}; >= max_gap_s: never)',
        min_value=0.0, min_exclusive=True, optional=True))
    extrapolation: str = field(default=DEFAULT_EXTRAPOLATION, metadata=_meta(
        KIND_STRING, 'beyond the data: none | hold | linear', choices=EXTRAPOLATIONS))
    max_extrapolation_s: float = field(default=DEFAULT_MAX_EXTRAPOLATION_S, metadata=_meta(
        KIND_DOUBLE, 'how far beyond the data hold/linear may go', min_value=0.0))
    qos: str = field(default='reliable', metadata=_meta(
        KIND_STRING, 'subscription reliability', choices=QOS_NAMES))
    qos_depth: int = field(default=100, metadata=_meta(
        KIND_INTEGER, 'subscription queue depth (TF sources: of /tf, the deepest TF source wins)',
        min_value=1, max_value=MAX_QUEUE_DEPTH))
    knot_spacing_r_s: float | None = field(default=None, metadata=_meta(
        KIND_DOUBLE, 'smoothing: rotation knot spacing (0: chosen from the data)',
        min_value=0.0, min_exclusive=True, optional=True))
    knot_spacing_p_s: float | None = field(default=None, metadata=_meta(
        KIND_DOUBLE, 'smoothing: position knot spacing (0: chosen from the data)',
        min_value=0.0, min_exclusive=True, optional=True))
    order: int = field(default=DEFAULT_CUMULATIVE_ORDER, metadata=_meta(
        KIND_INTEGER, 'cumulative: B-spline order', min_value=3, max_value=5))
    gp_noise: tuple[float, ...] = field(default=(), metadata=_meta(
        KIND_DOUBLE_ARRAY, 'gp: measurement noise [sigma_p_m, sigma_r_rad] of samples without '
        'a covariance (empty: estimated)'))
    gp_qc: tuple[float, ...] = field(default=(), metadata=_meta(
        KIND_DOUBLE_ARRAY, 'gp: prior power spectral densities [qc_p m^2/s^3, qc_r rad^2/s^3] '
        '(empty: estimated)'))
    time_offset_s: float = field(default=0.0, metadata=_meta(
        KIND_DOUBLE, "added to each sample's stamp: sample stamp + offset = the node's clock",
        min_value=-MAX_TIME_OFFSET_S, max_value=MAX_TIME_OFFSET_S))

    def validate(self) -> SourceConfig:
        """
        Check every field; return ``self``.

        Raises
        ------
        ConfigError
            Naming the parameter (``<name>.<field>``) and the value at fault.
        """
        _check_name(self.name, 'sources')
        _validate_fields(self, self.name)
        if self.type in VIEW_SOURCE_TYPES:
            for attr in ('parent_frame', 'child_frame'):
                if not getattr(self, attr).lstrip('/'):
                    raise ConfigError(
                        f'{self.name}.{attr} is required for a {self.type} source '
                        f'(got {getattr(self, attr)!r})')
            if self.parent_frame.lstrip('/') == self.child_frame.lstrip('/'):
                raise ConfigError(
                    f'{self.name}.parent_frame and {self.name}.child_frame are the same '
                    f'({self.parent_frame!r})')
            if self.type == 'chain' and self.topic:
                raise ConfigError(f'{self.name}.topic must be empty for a chain source (it '
                                  f'follows the configured sources and /tf; got {self.topic!r})')
        elif not self.topic:
            raise ConfigError(f"{self.name}.topic is required for a {self.type} source (got '')")
        _check_topic_names(self, self.name, ('topic',))
        return self

    def spline_options(self, method: str | None = None) -> dict[str, Any]:
        """
        Keyword options for ``PoseSpline(t_ns, p, q, method=method, **options)``.

        Parameters
        ----------
        method : str or None
            The method the spline is built with; None: the source's own.

        Returns
        -------
        dict
            ``extrapolation``, ``max_extrapolation_s``, ``max_gap_s`` and ``bridge_gap_s`` when
            set, and the method's
            own options (knot spacings for ``smoothing`` when set, ``order`` for
            ``cumulative``). Unset optional values are left out so that the core's defaults apply.
        """
        options: dict[str, Any] = {
            'extrapolation': self.extrapolation,
            'max_extrapolation_s': self.max_extrapolation_s,
        }
        if self.max_gap_s is not None:
            options['max_gap_s'] = self.max_gap_s
        if self.bridge_gap_s is not None:
            options['bridge_gap_s'] = self.bridge_gap_s
        options.update(method_options(method or self.method, self))
        return options

    @property
    def window_ns(self) -> int:
        """``window_s`` in integer nanoseconds."""
        return int(round(self.window_s * 1e9))

    @property
    def time_offset_ns(self) -> int:
        """``time_offset_s`` in integer nanoseconds."""
        return int(round(self.time_offset_s * 1e9))

    @property
    def topics(self) -> tuple[str, ...]:
        """Topics this source subscribes to."""
        if self.type == 'TF':
            return (self.topic,) if self.topic else ('/tf', '/tf_static')
        if self.type == 'chain':
            return ()
        return (self.topic,)


def method_options(method: str, source: SourceConfig) -> dict[str, Any]:
    """
    The method-specific keyword options of ``source`` for ``method``.

    Parameters
    ----------
    method : str
        A method name (the source's own, or one asked for in a request).
    source : SourceConfig
        Where the option values come from.

    Returns
    -------
    dict
        Only options that ``method`` takes.
    """
    options: dict[str, Any] = {}
    if method == 'smoothing':
        if source.knot_spacing_r_s is not None:
            options['knot_spacing_r_s'] = source.knot_spacing_r_s
        if source.knot_spacing_p_s is not None:
            options['knot_spacing_p_s'] = source.knot_spacing_p_s
    elif method == 'cumulative':
        options['order'] = source.order
    elif method == 'gp':
        if source.gp_noise:
            options['gp_noise'] = tuple(source.gp_noise)
        if source.gp_qc:
            options['gp_qc'] = tuple(source.gp_qc)
    return options


@dataclass(frozen=True)
class RateOutputConfig:
    """
    A pose published at a fixed rate, ``delay_s`` behind the newest sample of its source.

    Attributes
    ----------
    name : str
        Output name (parameter prefix).
    source : str
        The source to interpolate.
    rate_hz : float
        Publishing rate.
    delay_s : float
        How far behind the source's newest sample the published stamp is.
    topic : str
        PoseStamped topic; empty: ``~/<name>/pose``.
    frame_id : str
        ``header.frame_id`` of what is published; empty: the source's parent frame.
    method : str
        Interpolation method; empty: the source's.
    publish_twist : bool
        Also publish ``TwistStamped`` (on ``twist_topic``, empty: ``~/<name>/twist``).
    twist_topic : str
        See ``publish_twist``.
    publish_tf : bool
        Also broadcast the pose on ``/tf`` as ``frame_id`` -> ``tf_child_frame``.
    tf_child_frame : str
        Child frame of the broadcast; empty: the source's child frame, else ``<name>``.
    publish_covariance : bool
        Also publish the pose with its covariance as ``PoseWithCovarianceStamped`` (on
        ``covariance_topic``, empty: ``<pose topic>/with_covariance``).
    covariance_topic : str
        See ``publish_covariance``.
    """

    name: str = field(metadata=_meta(KIND_STRING, 'output name', parameter=False))
    source: str = field(default='', metadata=_meta(KIND_STRING, 'source to publish'))
    rate_hz: float = field(default=10.0, metadata=_meta(
        KIND_DOUBLE, 'publishing rate', min_value=0.0, min_exclusive=True, max_value=MAX_RATE_HZ))
    delay_s: float = field(default=0.1, metadata=_meta(
        KIND_DOUBLE, 'published stamp = newest sample stamp - delay_s', min_value=0.0))
    topic: str = field(default='', metadata=_meta(
        KIND_STRING, 'PoseStamped topic (empty: ~/<output>/pose)'))
    frame_id: str = field(default='', metadata=_meta(
        KIND_STRING, "header.frame_id (empty: the source's parent frame)"))
    method: str = field(default='', metadata=_meta(
        KIND_STRING, "interpolation method (empty: the source's)", choices=('',) + METHODS))
    publish_twist: bool = field(default=False, metadata=_meta(
        KIND_BOOL, 'also publish TwistStamped'))
    twist_topic: str = field(default='', metadata=_meta(
        KIND_STRING, 'TwistStamped topic (empty: ~/<output>/twist)'))
    publish_tf: bool = field(default=False, metadata=_meta(KIND_BOOL, 'also broadcast on /tf'))
    tf_child_frame: str = field(default='', metadata=_meta(
        KIND_STRING, "child frame of the broadcast (empty: the source's child frame)"))
    publish_covariance: bool = field(default=False, metadata=_meta(
        KIND_BOOL, 'also publish PoseWithCovarianceStamped'))
    covariance_topic: str = field(default='', metadata=_meta(
        KIND_STRING, 'PoseWithCovarianceStamped topic (empty: <pose topic>/with_covariance)'))

    @property
    def delay_ns(self) -> int:
        """``delay_s`` in integer nanoseconds."""
        return int(round(self.delay_s * 1e9))

    def validate(self, source_names: Iterable[str] = ()) -> RateOutputConfig:
        """Check every field (and that ``source`` is configured); return ``self``."""
        _check_name(self.name, 'outputs')
        _validate_fields(self, self.name)
        _check_topic_names(self, self.name, ('topic', 'twist_topic', 'covariance_topic'))
        _check_source_ref(self.name, self.source, source_names)
        return self


@dataclass(frozen=True)
class TriggerOutputConfig:
    """
    A pose published at the stamp of each message on a trigger topic ("the pose at image time").

    Attributes
    ----------
    name : str
        Trigger name (parameter prefix).
    source : str
        The source to interpolate.
    topic : str
        Trigger topic.
    type : str
        Trigger message type (one of :data:`TRIGGER_TYPES`).
    output_topic : str
        PoseStamped topic; empty: ``~/<name>/pose``.
    method : str
        Interpolation method; empty: the source's.
    queue_size : int
        Triggers waiting for the spline to cover them; the oldest is dropped when full.
    max_wait_s : float
        A trigger not servable after this long (node clock) is dropped.
    qos, qos_depth : str, int
        Subscription QoS of the trigger topic.
    publish_covariance : bool
        Also publish the pose with its covariance as ``PoseWithCovarianceStamped`` (on
        ``covariance_topic``, empty: ``<output topic>/with_covariance``).
    covariance_topic : str
        See ``publish_covariance``.
    """

    name: str = field(metadata=_meta(KIND_STRING, 'trigger name', parameter=False))
    source: str = field(default='', metadata=_meta(KIND_STRING, 'source to interpolate'))
    topic: str = field(default='', metadata=_meta(KIND_STRING, 'trigger topic'))
    type: str = field(default='Header', metadata=_meta(
        KIND_STRING, 'trigger message type', choices=TRIGGER_TYPES))
    output_topic: str = field(default='', metadata=_meta(
        KIND_STRING, 'PoseStamped topic (empty: ~/<trigger>/pose)'))
    method: str = field(default='', metadata=_meta(
        KIND_STRING, "interpolation method (empty: the source's)", choices=('',) + METHODS))
    queue_size: int = field(default=100, metadata=_meta(
        KIND_INTEGER, 'triggers waiting to be served', min_value=1, max_value=MAX_QUEUE_DEPTH))
    max_wait_s: float = field(default=2.0, metadata=_meta(
        KIND_DOUBLE, 'a trigger not servable after this long is dropped', min_value=0.0,
        min_exclusive=True))
    qos: str = field(default='best_effort', metadata=_meta(
        KIND_STRING, 'trigger subscription reliability', choices=QOS_NAMES))
    qos_depth: int = field(default=10, metadata=_meta(
        KIND_INTEGER, 'trigger subscription queue depth', min_value=1,
        max_value=MAX_QUEUE_DEPTH))
    publish_covariance: bool = field(default=False, metadata=_meta(
        KIND_BOOL, 'also publish PoseWithCovarianceStamped'))
    covariance_topic: str = field(default='', metadata=_meta(
        KIND_STRING, 'PoseWithCovarianceStamped topic (empty: <output topic>/with_covariance)'))

    def validate(self, source_names: Iterable[str] = ()) -> TriggerOutputConfig:
        """Check every field (and that ``source`` is configured); return ``self``."""
        _check_name(self.name, 'triggers')
        _validate_fields(self, self.name)
        if not self.topic:
            raise ConfigError(f"{self.name}.topic is required for a trigger (got '')")
        _check_topic_names(self, self.name, ('topic', 'output_topic', 'covariance_topic'))
        _check_source_ref(self.name, self.source, source_names)
        return self


@dataclass(frozen=True)
class NodeConfig:
    """
    The whole node: its sources, outputs, triggers and node-level limits.

    Attributes
    ----------
    sources : tuple of SourceConfig
    outputs : tuple of RateOutputConfig
    triggers : tuple of TriggerOutputConfig
    max_stamps : int
        Largest number of stamps one GetPose request may hold.
    diagnostics_rate_hz : float
        Rate of ``/diagnostics`` (0: off).
    stale_after_s : float
        A source whose newest sample is older than this (node clock) is reported WARN.
    warn_throttle_s : float
        Minimum seconds between two warnings of the same kind.
    max_ahead_s : float
        A sample stamped further ahead of the node's clock is dropped (0: no check).
    max_position_m : float
        A sample with a position coordinate beyond this is dropped.
    max_request_s : float
        A get_pose request still being evaluated after this long is refused.
    tf_method : str
        Interpolation method of every dynamic ``/tf`` edge that ``tf_edge_methods`` does not name.
    tf_edge_methods : tuple of str
        ``parent->child:method`` items, one edge each (``map->odom:linear``: a localiser's
        staircase, on which a spline overshoots).
    tf_max_frames, tf_max_new_frames_per_message : int
        The TF tree's budgets: frames in all, new frames per message.
    tf_forget_after_s : float
        An unused dynamic TF edge silent this long (steady s) is forgotten.
    """

    sources: tuple[SourceConfig, ...] = field(default=(), metadata=_meta(
        KIND_STRING_ARRAY, 'source names', parameter=False))
    outputs: tuple[RateOutputConfig, ...] = field(default=(), metadata=_meta(
        KIND_STRING_ARRAY, 'rate output names', parameter=False))
    triggers: tuple[TriggerOutputConfig, ...] = field(default=(), metadata=_meta(
        KIND_STRING_ARRAY, 'trigger output names', parameter=False))
    max_stamps: int = field(default=100000, metadata=_meta(
        KIND_INTEGER, 'largest number of stamps in one get_pose request', min_value=1,
        max_value=MAX_STAMPS_LIMIT))
    diagnostics_rate_hz: float = field(default=1.0, metadata=_meta(
        KIND_DOUBLE, 'rate of /diagnostics (0: off)', min_value=0.0, max_value=100.0))
    stale_after_s: float = field(default=1.0, metadata=_meta(
        KIND_DOUBLE, 'diagnostics: WARN when the newest sample is older than this',
        min_value=0.0, min_exclusive=True))
    warn_throttle_s: float = field(default=5.0, metadata=_meta(
        KIND_DOUBLE, 'minimum seconds between two warnings of one kind', min_value=0.0))
    max_ahead_s: float = field(default=DEFAULT_MAX_AHEAD_S, metadata=_meta(
        KIND_DOUBLE, 'drop a sample stamped further than this ahead of the node clock '
        '(0: no check, for stamps from another clock)', min_value=0.0))
    max_position_m: float = field(default=DEFAULT_MAX_POSITION_M, metadata=_meta(
        KIND_DOUBLE, 'drop a sample with a position coordinate beyond this (m)',
        min_value=0.0, min_exclusive=True))
    max_request_s: float = field(default=DEFAULT_MAX_REQUEST_S, metadata=_meta(
        KIND_DOUBLE, 'refuse a get_pose request still unanswered after this many seconds',
        min_value=0.0, min_exclusive=True, max_value=MAX_REQUEST_S_LIMIT))
    tf_method: str = field(default=DEFAULT_METHOD, metadata=_meta(
        KIND_STRING, 'interpolation method of the /tf edges', choices=METHODS))
    tf_edge_methods: tuple[str, ...] = field(default=(), metadata=_meta(
        KIND_STRING_ARRAY, "per-edge methods 'parent->child:method' (e.g. 'map->odom:linear')"))
    # The TF tree's budgets (read at start only: a participant cannot raise them while the node
    # runs). The defaults hold a large real robot; the upper limits keep one setting from
    # letting the tree take the machine's memory (a frame costs about 1-2 KiB, docs/node.md).
    tf_max_frames: int = field(default=1000, metadata=_meta(
        KIND_INTEGER, 'frames the TF tree holds at most; transforms naming more are dropped '
        "(counted as 'frame_budget')", min_value=2, max_value=MAX_TF_FRAMES))
    tf_max_new_frames_per_message: int = field(default=500, metadata=_meta(
        KIND_INTEGER, 'new frames one /tf or /tf_static message may add; its other new frames '
        "are dropped (counted as 'message_frame_budget')", min_value=2,
        max_value=MAX_TF_FRAMES))
    tf_forget_after_s: float = field(default=60.0, metadata=_meta(
        KIND_DOUBLE, 'a dynamic TF edge no source needs is forgotten after this many seconds '
        'without a transform (steady clock)', min_value=0.0, min_exclusive=True,
        max_value=MAX_WINDOW_S))

    def validate(self) -> NodeConfig:
        """Check every source, output and trigger, and that names are unique; return ``self``."""
        _validate_fields(self, '')
        seen: dict[str, str] = {}
        for group, items in (('sources', self.sources), ('outputs', self.outputs),
                             ('triggers', self.triggers)):
            for item in items:
                if item.name in seen:
                    raise ConfigError(
                        f'{group}: name {item.name!r} is used twice (also in {seen[item.name]}); '
                        'source, output and trigger names share one parameter namespace')
                seen[item.name] = group
        names = [s.name for s in self.sources]
        for source in self.sources:
            source.validate()
        try:
            parse_edge_methods(self.tf_edge_methods)
        except ConfigError as err:
            raise ConfigError(f'tf_edge_methods: {err}') from err
        for source in self.sources:
            # In the node (not offline, where --method sets a TF chain's edges) a view has no
            # method of its own: say where it goes instead of ignoring it.
            if source.type in VIEW_SOURCE_TYPES and source.time_offset_s != 0.0:
                raise ConfigError(
                    f'{source.name}.time_offset_s = {source.time_offset_s!r}: a {source.type} '
                    f'source has one clock per edge, not one of its own (a configured '
                    f"source's edge takes that source's time_offset_s; TF edges take none); "
                    f'leave {source.name}.time_offset_s at 0.0')
            if source.type in VIEW_SOURCE_TYPES and source.method != DEFAULT_METHOD:
                raise ConfigError(
                    f'{source.name}.method = {source.method!r} has no effect on a {source.type} '
                    f'source: each edge of its chain has its own method (TF edges: tf_method, '
                    f"or tf_edge_methods such as ['odom->base_link:{source.method}']; a "
                    f"configured source's edge: that source's method); leave "
                    f'{source.name}.method at {DEFAULT_METHOD!r}')
        chains = [s.name for s in self.sources if s.type == 'chain']
        for source in self.sources:
            if chains and source.type not in VIEW_SOURCE_TYPES and (
                    bool(source.parent_frame) != bool(source.child_frame)):
                have, missing = (('parent_frame', 'child_frame') if source.parent_frame
                                 else ('child_frame', 'parent_frame'))
                raise ConfigError(
                    f'{source.name}.{missing} is empty but {source.name}.{have} is '
                    f'{getattr(source, have)!r}: a source is an edge of the chains '
                    f'({", ".join(chains)}) only with both frames; set {source.name}.{missing} '
                    f'or clear {source.name}.{have}')
        for output in self.outputs:
            output.validate(names)
        for trigger in self.triggers:
            trigger.validate(names)
        return self

    def source(self, name: str) -> SourceConfig:
        """The source called ``name``; ConfigError listing the configured ones otherwise."""
        for source in self.sources:
            if source.name == name:
                return source
        raise ConfigError(
            f'unknown source {name!r}; configured: {", ".join(self.source_names) or "(none)"}')

    @property
    def source_names(self) -> tuple[str, ...]:
        """Names of the configured sources, in order."""
        return tuple(s.name for s in self.sources)


# ---------------------------------------------------------------------------------------------
# Parameter specifications (what the node declares) and building configs from flat parameters.


@dataclass(frozen=True)
class ParameterSpec:
    """
    One ROS parameter as the node declares it.

    Attributes
    ----------
    name : str
        Full parameter name (``<prefix>.<field>`` or a node-level name).
    field_name : str
        The dataclass field it fills.
    kind : str
        ``string`` | ``double`` | ``integer`` | ``bool`` | ``string_array``.
    default : Any
        Default as a ROS value (optional floats: ``0.0``).
    description : str
        Human text, with the allowed choices appended.
    choices : tuple of str or None
    min_value, max_value : float or None
    min_exclusive : bool
    optional : bool
        ``0.0`` means ``None`` (automatic).
    """

    name: str
    field_name: str
    kind: str
    default: Any
    description: str
    choices: tuple[str, ...] | None = None
    min_value: float | None = None
    max_value: float | None = None
    min_exclusive: bool = False
    optional: bool = False


def _specs_of(cls: type, prefix: str) -> list[ParameterSpec]:
    specs = []
    for f in fields(cls):
        meta = f.metadata
        if not meta.get('parameter', True):
            continue
        default = f.default
        if meta['optional'] and default is None:
            default = 0.0
        description = meta['description']
        if meta['choices']:
            description += ' (one of: ' + ', '.join(repr(c) for c in meta['choices']) + ')'
        specs.append(ParameterSpec(
            name=f'{prefix}.{f.name}' if prefix else f.name, field_name=f.name,
            kind=meta['kind'], default=default, description=description,
            choices=meta['choices'], min_value=meta['min_value'], max_value=meta['max_value'],
            min_exclusive=meta['min_exclusive'], optional=meta['optional']))
    return specs


def node_parameter_specs() -> list[ParameterSpec]:
    """Node-level parameters (``sources``, ``outputs``, ``triggers``, limits)."""
    lists = [
        ParameterSpec('sources', 'sources', KIND_STRING_ARRAY, [], 'names of the pose sources'),
        ParameterSpec('outputs', 'outputs', KIND_STRING_ARRAY, [], 'names of the rate outputs'),
        ParameterSpec('triggers', 'triggers', KIND_STRING_ARRAY, [],
                      'names of the trigger outputs'),
    ]
    return lists + _specs_of(NodeConfig, '')


def source_parameter_specs(name: str) -> list[ParameterSpec]:
    """Parameters of the source ``name``."""
    return _specs_of(SourceConfig, name)


def output_parameter_specs(name: str) -> list[ParameterSpec]:
    """Parameters of the rate output ``name``."""
    return _specs_of(RateOutputConfig, name)


def trigger_parameter_specs(name: str) -> list[ParameterSpec]:
    """Parameters of the trigger output ``name``."""
    return _specs_of(TriggerOutputConfig, name)


def parameter_specs(source_names: Iterable[str] = (), output_names: Iterable[str] = (),
                    trigger_names: Iterable[str] = ()) -> list[ParameterSpec]:
    """Every parameter of a node with these sources, outputs and triggers."""
    specs = node_parameter_specs()
    for name in source_names:
        specs += source_parameter_specs(name)
    for name in output_names:
        specs += output_parameter_specs(name)
    for name in trigger_names:
        specs += trigger_parameter_specs(name)
    return specs


def check_value(spec: ParameterSpec, value: Any) -> Any:
    """
    Check one ROS parameter value against its spec and convert it to the dataclass value.

    Parameters
    ----------
    spec : ParameterSpec
    value : Any
        As read from a parameter file or a ROS parameter.

    Returns
    -------
    Any
        The field value (optional floats: ``0.0`` becomes ``None``).

    Raises
    ------
    ConfigError
        Naming ``spec.name``, the value and what was expected.
    """
    kind = spec.kind
    if kind == KIND_STRING:
        if not isinstance(value, str):
            raise ConfigError(f'{spec.name} must be a string, got {value!r} '
                              f'({type(value).__name__})')
    elif kind == KIND_BOOL:
        if not isinstance(value, bool):
            raise ConfigError(f'{spec.name} must be a bool, got {value!r} '
                              f'({type(value).__name__})')
    elif kind == KIND_INTEGER:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f'{spec.name} must be an integer, got {value!r} '
                              f'({type(value).__name__})')
    elif kind == KIND_DOUBLE:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f'{spec.name} must be a number, got {value!r} '
                              f'({type(value).__name__})')
        if isinstance(value, int):
            # rclpy refuses an integer for a double parameter (the node would not start), so a
            # parameter file is judged the same way here: the tool and the node agree on it.
            raise ConfigError(f'{spec.name} must be a double: write {float(value)!r}, not '
                              f'{value!r} (the node refuses an integer for a double parameter)')
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f'{spec.name} must be finite, got {value!r}')
    elif kind == KIND_STRING_ARRAY:
        if isinstance(value, str) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f'{spec.name} must be a list of strings, got {value!r}')
        return tuple(value)
    elif kind == KIND_DOUBLE_ARRAY:
        return _check_pair_value(spec.name, value)
    if spec.optional and value == 0.0:
        return None
    _check_range(spec.name, value, spec.choices, spec.min_value, spec.max_value,
                 spec.min_exclusive)
    return value


def _check_pair_value(name: str, value: Any) -> tuple[float, ...]:
    # The gp options: empty (estimated) or two positive finite numbers.
    if isinstance(value, (str, bytes)) or not hasattr(value, '__len__'):
        raise ConfigError(f'{name} must be a list of two positive numbers or empty, '
                          f'got {value!r}')
    items = list(value)
    if len(items) not in (0, 2) or not all(
            not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
            and v > 0.0 for v in items):
        raise ConfigError(f'{name} must be two positive finite numbers or empty, got {value!r}')
    return tuple(float(v) for v in items)


def _check_range(name: str, value: Any, choices, min_value, max_value, min_exclusive) -> None:
    if choices is not None and value not in choices:
        raise ConfigError(f'{name} must be one of {", ".join(repr(c) for c in choices)}; '
                          f'got {value!r}')
    if min_value is not None:
        if (value <= min_value) if min_exclusive else (value < min_value):
            relation = '>' if min_exclusive else '>='
            raise ConfigError(f'{name} must be {relation} {min_value}, got {value!r}')
    if max_value is not None and value > max_value:
        raise ConfigError(f'{name} must be <= {max_value}, got {value!r}')


def _validate_fields(obj: Any, prefix: str) -> None:
    for spec in _specs_of(type(obj), prefix):
        value = getattr(obj, spec.field_name)
        if spec.optional and value is None:
            continue
        # A field holds None for "automatic": there, 0.0 is a value out of range like any other.
        check_value(replace(spec, optional=False), value)


def _check_topic_names(obj: Any, prefix: str, attrs: tuple[str, ...]) -> None:
    for attr in attrs:
        value = getattr(obj, attr)
        if value and ('__' in value or not _TOPIC_NAME_RE.match(value)):
            raise ConfigError(
                f'{prefix}.{attr} = {value!r} is not a valid ROS 2 topic name (tokens of '
                f"letters, digits and '_' not starting with a digit, joined by '/'; "
                f"no '__'; a ROS 1 name such as 'ORB-SLAM' needs a remap)")


def _check_name(name: Any, group: str) -> None:
    if not isinstance(name, str) or not name or not name.replace('_', 'a').isalnum() \
            or name[0].isdigit():
        raise ConfigError(f'{group}: {name!r} is not a valid name (letters, digits and _, '
                          'not starting with a digit)')


def _check_source_ref(owner: str, source: str, source_names: Iterable[str]) -> None:
    names = list(source_names)
    if source not in names:
        raise ConfigError(f'{owner}.source is {source!r}, which is not a configured source; '
                          f'configured: {", ".join(names) or "(none)"}')


#: Parameters that rclpy or rcl may hold for any node; never judged as ours.
ROS_OWN_PARAMETERS = frozenset({'use_sim_time', 'start_type_description_service'})
#: Prefixes of parameters that ROS itself reads (QoS overrides of publishers and subscriptions).
ROS_OWN_PREFIXES = ('qos_overrides.',)


def nearest_parameter(name: str, known: Iterable[str]) -> str | None:
    """The known parameter name closest to ``name`` (a likely misspelling of it), or None."""
    matches = difflib.get_close_matches(name, sorted(known), n=1, cutoff=0.6)
    return matches[0] if matches else None


def judge_unknown_parameters(names: Iterable[str], known: Iterable[str],
                             blocks: Iterable[str]) -> tuple[list[str], list[str]]:
    """
    The unknown parameter names among ``names``: which to refuse and which to warn about.

    One rule for the node (its overrides, after declaring) and the tool (``--config``): a name
    inside the block of a configured source, output or trigger (``odom.methd`` with ``odom``
    configured) can only be meant for this node, so it is refused; any other unknown name may
    belong to another node sharing the file's ``/**`` section, so it is only warned about.
    ROS's own parameters (``use_sim_time``, ``qos_overrides.*``) are never judged.

    Returns
    -------
    tuple of (list of str, list of str)
        Refused and warned names, each as ``"key (did you mean 'nearest'?)"`` where a known name
        is close.
    """
    known = set(known) | ROS_OWN_PARAMETERS
    blocks = set(blocks)
    refused: list[str] = []
    warned: list[str] = []
    for name in sorted(names):
        if name in known or name.startswith(ROS_OWN_PREFIXES):
            continue
        near = nearest_parameter(name, known)
        text = name if near is None else f'{name} (did you mean {near!r}?)'
        (refused if name.partition('.')[0] in blocks else warned).append(text)
    return refused, warned


def unknown_parameters_warning(warned: list[str]) -> str:
    """The one line a node or the tool prints for unknown names outside its own blocks."""
    return (f'ignoring unknown parameter(s): {"; ".join(warned)} (not a parameter of '
            'pose_interp; meant for another node?)')


def _checked_values(specs: list[ParameterSpec], params: Mapping[str, Any]) -> dict[str, Any]:
    """Field name to checked value, for the specs that ``params`` sets."""
    return {spec.field_name: check_value(spec, params[spec.name])
            for spec in specs if spec.name in params}


def _build(cls: type, name: str, specs: list[ParameterSpec], params: Mapping[str, Any]):
    return cls(name=name, **_checked_values(specs, params))


def config_from_parameters(params: Mapping[str, Any],
                           warn: Callable[[str], None] | None = None) -> NodeConfig:
    """
    Build and validate a :class:`NodeConfig` from flat parameters (``'N.topic': '/x'``, ...).

    Parameters
    ----------
    params : mapping
        Parameter name to value; missing names take their defaults. Unknown names are judged
        by :func:`judge_unknown_parameters`, as the node judges its overrides: one inside a
        configured source's, output's or trigger's block is refused, any other is passed to
        ``warn`` (one line naming each key and the nearest known name).
    warn : callable, optional
        Takes the warning line; ``None`` drops it.

    Returns
    -------
    NodeConfig
        Validated.

    Raises
    ------
    ConfigError
        Naming the parameter and value at fault.
    """
    node_values = _checked_values(node_parameter_specs(), params)
    source_names = node_values.pop('sources', ())
    output_names = node_values.pop('outputs', ())
    trigger_names = node_values.pop('triggers', ())
    known = {s.name for s in parameter_specs(source_names, output_names, trigger_names)}
    refused, warned = judge_unknown_parameters(
        params, known, (*source_names, *output_names, *trigger_names))
    if refused:
        raise ConfigError(f'unknown parameter(s): {"; ".join(refused)} (configured sources: '
                          f'{", ".join(source_names) or "(none)"}; outputs: '
                          f'{", ".join(output_names) or "(none)"}; triggers: '
                          f'{", ".join(trigger_names) or "(none)"})')
    if warned and warn is not None:
        warn(unknown_parameters_warning(warned))
    for group, names in (('sources', source_names), ('outputs', output_names),
                         ('triggers', trigger_names)):
        for name in names:
            _check_name(name, group)
    sources = tuple(_build(SourceConfig, n, source_parameter_specs(n), params)
                    for n in source_names)
    outputs = tuple(_build(RateOutputConfig, n, output_parameter_specs(n), params)
                    for n in output_names)
    triggers = tuple(_build(TriggerOutputConfig, n, trigger_parameter_specs(n), params)
                     for n in trigger_names)
    return NodeConfig(sources=sources, outputs=outputs, triggers=triggers,
                      **node_values).validate()


def config_to_parameters(config: NodeConfig) -> dict[str, Any]:
    """
    Flat ROS parameters of ``config`` (the inverse of :func:`config_from_parameters`).

    Optional floats set to ``None`` come out as ``0.0``.
    """
    params: dict[str, Any] = {
        'sources': [s.name for s in config.sources],
        'outputs': [o.name for o in config.outputs],
        'triggers': [t.name for t in config.triggers],
    }
    for spec in _specs_of(NodeConfig, ''):
        value = getattr(config, spec.field_name)
        params[spec.name] = list(value) if spec.kind == KIND_STRING_ARRAY else value
    for group, spec_fn in ((config.sources, source_parameter_specs),
                           (config.outputs, output_parameter_specs),
                           (config.triggers, trigger_parameter_specs)):
        for item in group:
            for spec in spec_fn(item.name):
                value = getattr(item, spec.field_name)
                if spec.kind == KIND_DOUBLE_ARRAY:
                    value = list(value)
                params[spec.name] = 0.0 if value is None else value
    return params


def flatten_parameters(tree: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """
    Flatten nested YAML mappings into dotted ROS parameter names, as rclpy does.

    ``{'gt': {'topic': '/x'}}`` becomes ``{'gt.topic': '/x'}``.
    """
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}.{key}' if prefix else str(key)
        if isinstance(value, Mapping):
            flat.update(flatten_parameters(value, name))
        else:
            flat[name] = value
    return flat


def load_parameter_file(path: str | Path, node_name: str = DEFAULT_NODE_NAME,
                        warn: Callable[[str], None] | None = None) -> NodeConfig:
    """
    Read a ROS 2 parameter file (``<node>: ros__parameters: ...``) into a :class:`NodeConfig`.

    Parameters
    ----------
    path : str or Path
        YAML file. Sections for ``/**``, ``node_name`` and ``/node_name`` are merged in that order,
        as ROS does for a node of that name.
    node_name : str
        Which node's section to read.
    warn : callable, optional
        Takes the line about unknown names outside the node's own blocks (see
        :func:`config_from_parameters`).

    Raises
    ------
    ConfigError
        When the file cannot be read, holds no section for the node, or holds a bad value.
    """
    import yaml  # only the file loader needs it

    path = Path(path)
    try:
        tree = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f'cannot read parameter file {str(path)!r}: {err}') from err
    if not isinstance(tree, Mapping):
        raise ConfigError(f'parameter file {str(path)!r} does not hold a mapping of node names')
    params: dict[str, Any] = {}
    found = False
    for key in ('/**', node_name, '/' + node_name):
        section = tree.get(key)
        if section is None:
            continue
        if not isinstance(section, Mapping) or not isinstance(
                section.get('ros__parameters'), Mapping):
            raise ConfigError(f'parameter file {str(path)!r}: section {key!r} has no '
                              'ros__parameters mapping')
        found = True
        params.update(flatten_parameters(section['ros__parameters']))
    if not found:
        raise ConfigError(f'parameter file {str(path)!r} has no section for node {node_name!r} '
                          f'(sections: {", ".join(map(str, tree)) or "(none)"})')
    return config_from_parameters(params, warn)

