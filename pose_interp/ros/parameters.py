"""
ROS parameters declared from :mod:`pose_interp.config`, with descriptors, and runtime changes.

:func:`declare_parameters` builds the node's configuration at start; :class:`RuntimeParameters`
checks a change made while the node runs (:func:`check_runtime_change`) and puts it into the
running configuration, the sources, outputs and triggers.

The parameter names, types, ranges, defaults and descriptions all come from the config's
dataclasses (:func:`pose_interp.config.parameter_specs`): nothing is repeated here.
"""

from __future__ import annotations

from dataclasses import replace
import sys
from typing import Any, Sequence

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.parameter import Parameter

from pose_interp.config import (
    KIND_BOOL,
    KIND_DOUBLE,
    KIND_DOUBLE_ARRAY,
    KIND_INTEGER,
    KIND_STRING,
    KIND_STRING_ARRAY,
    VIEW_SOURCE_TYPES,
    NodeConfig,
    ParameterSpec,
    check_value,
    config_from_parameters,
    judge_unknown_parameters,
    node_parameter_specs,
    output_parameter_specs,
    source_parameter_specs,
    trigger_parameter_specs,
    unknown_parameters_warning,
)
from pose_interp.core.errors import ConfigError
from pose_interp.store import SourceStore
from pose_interp.time_policy import SampleLimits

_TYPES = {
    KIND_STRING: ParameterType.PARAMETER_STRING,
    KIND_DOUBLE: ParameterType.PARAMETER_DOUBLE,
    KIND_INTEGER: ParameterType.PARAMETER_INTEGER,
    KIND_BOOL: ParameterType.PARAMETER_BOOL,
    KIND_STRING_ARRAY: ParameterType.PARAMETER_STRING_ARRAY,
    KIND_DOUBLE_ARRAY: ParameterType.PARAMETER_DOUBLE_ARRAY,
}
_TYPE_NAMES = {
    KIND_STRING: 'a string', KIND_DOUBLE: 'a double (write 30.0, not 30)',
    KIND_INTEGER: 'an integer', KIND_BOOL: 'a bool', KIND_STRING_ARRAY: 'a string array',
    KIND_DOUBLE_ARRAY: 'a double array',
}

# Fields that may change while the node runs; changing anything else needs a restart (it would
# mean new subscriptions, publishers or timers).
RUNTIME_SOURCE_FIELDS = frozenset({
    'method', 'window_s', 'max_gap_s', 'bridge_gap_s', 'extrapolation', 'max_extrapolation_s',
    'knot_spacing_r_s', 'knot_spacing_p_s', 'order', 'time_offset_s',
})
RUNTIME_OUTPUT_FIELDS = frozenset({'delay_s', 'method'})
RUNTIME_TRIGGER_FIELDS = frozenset({'method', 'max_wait_s'})
RUNTIME_NODE_FIELDS = frozenset({'max_stamps', 'stale_after_s', 'warn_throttle_s',
                                 'max_ahead_s', 'max_position_m', 'max_request_s'})


def descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` of ``spec``: type, description, range."""
    desc = ParameterDescriptor(name=spec.name, type=_TYPES[spec.kind],
                               description=spec.description)
    if spec.choices:
        desc.additional_constraints = 'one of: ' + ', '.join(repr(c) for c in spec.choices)
    if spec.kind == KIND_DOUBLE and (spec.min_value is not None or spec.max_value is not None):
        low = -sys.float_info.max if spec.min_value is None else float(spec.min_value)
        high = sys.float_info.max if spec.max_value is None else float(spec.max_value)
        desc.floating_point_range = [FloatingPointRange(from_value=low, to_value=high, step=0.0)]
        if spec.min_exclusive:
            extra = f'> {spec.min_value}' + (' (0 means automatic)' if spec.optional else '')
            desc.additional_constraints = extra
    if spec.kind == KIND_INTEGER and (spec.min_value is not None or spec.max_value is not None):
        low = -(2 ** 63) if spec.min_value is None else int(spec.min_value)
        high = 2 ** 63 - 1 if spec.max_value is None else int(spec.max_value)
        desc.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
    return desc


def _declare(node, spec: ParameterSpec) -> Any:
    # An empty list would be declared as a byte array: declare string arrays by type.
    default = Parameter.Type.STRING_ARRAY if spec.kind == KIND_STRING_ARRAY else spec.default
    if spec.kind == KIND_DOUBLE_ARRAY:
        default = list(spec.default) if spec.default else Parameter.Type.DOUBLE_ARRAY
    try:
        param = node.declare_parameter(spec.name, default, descriptor(spec))
    except Exception as err:  # rclpy raises several unrelated exception types here
        raise ConfigError(f'parameter {spec.name!r} must be {_TYPE_NAMES[spec.kind]} within '
                          f'its range: {err}') from err
    value = param.value
    if spec.kind in (KIND_STRING_ARRAY, KIND_DOUBLE_ARRAY):
        value = list(value) if value is not None else []
    return value


def declare_parameters(node) -> NodeConfig:
    """
    Declare every parameter of the node, then build and validate its configuration.

    Parameters
    ----------
    node : rclpy.node.Node
        With its parameter overrides (``--params-file``, ``parameter_overrides``).

    Returns
    -------
    NodeConfig

    Raises
    ------
    ConfigError
        A wrong type or value, naming the parameter.
    """
    values: dict[str, Any] = {}
    for spec in node_parameter_specs():
        values[spec.name] = _declare(node, spec)
    for group, spec_fn in (('sources', source_parameter_specs),
                           ('outputs', output_parameter_specs),
                           ('triggers', trigger_parameter_specs)):
        for name in values[group]:
            if not isinstance(name, str) or not name:
                raise ConfigError(f'parameter {group!r} holds an empty name: {values[group]!r}')
            for spec in spec_fn(name):
                values[spec.name] = _declare(node, spec)
    config = config_from_parameters(values)
    _judge_overrides(node, config)
    return config


def _judge_overrides(node, config: NodeConfig) -> None:
    """
    Refuse or warn about overrides the node never declared (``--params-file``, ``-p``).

    rclpy ignores them without a word, so a misspelled ``odom.methd`` would leave the source on
    its default method. The rule is the tool's (``judge_unknown_parameters``).
    """
    # rclpy keeps the overrides it resolved for this node (its name's and the /** sections) in
    # this attribute; no public accessor exists in Jazzy.
    overrides = getattr(node, '_parameter_overrides', None) or {}
    undeclared = [name for name in overrides if not node.has_parameter(name)]
    if not undeclared:
        return
    declared = node.list_parameters([], 0).names  # every declared name, rclpy's own included
    blocks = (*config.source_names, *(o.name for o in config.outputs),
              *(t.name for t in config.triggers))
    refused, warned = judge_unknown_parameters(undeclared, declared, blocks)
    if refused:
        raise ConfigError(f'unknown parameter(s): {"; ".join(refused)}')
    if warned:
        node.get_logger().warning(unknown_parameters_warning(warned))


def check_runtime_change(config: NodeConfig, name: str, value: Any) -> tuple[str, Any]:
    """
    Whether ``name`` may take ``value`` now, and the value as the configuration holds it.

    Parameters
    ----------
    config : NodeConfig
        The running configuration.
    name : str
        Full parameter name.
    value : Any
        The proposed value (a Python value, as ``Parameter.value`` gives).

    Returns
    -------
    tuple of (str, Any)
        Why the change is refused (``''`` when it may be made), and the field value
        (:func:`pose_interp.config.check_value`: optional floats at ``0.0`` become ``None``).
    """
    if name == 'use_sim_time':
        return '', value
    prefix, _, field_name = name.rpartition('.')
    if not prefix:
        specs = {s.name: s for s in node_parameter_specs()}
        allowed = RUNTIME_NODE_FIELDS
        field_name = name
    elif prefix in config.source_names:
        specs = {s.name: s for s in source_parameter_specs(prefix)}
        allowed = RUNTIME_SOURCE_FIELDS
    elif prefix in {o.name for o in config.outputs}:
        specs = {s.name: s for s in output_parameter_specs(prefix)}
        allowed = RUNTIME_OUTPUT_FIELDS
    elif prefix in {t.name for t in config.triggers}:
        specs = {s.name: s for s in trigger_parameter_specs(prefix)}
        allowed = RUNTIME_TRIGGER_FIELDS
    else:
        return f'{name}: not a parameter of this node', value
    spec = specs.get(name)
    if spec is None:
        return f'{name}: not a parameter of this node', value
    if field_name in ('method', 'time_offset_s') and prefix in config.source_names and \
            config.source(prefix).type in VIEW_SOURCE_TYPES:
        kind = config.source(prefix).type
        if field_name == 'method':
            return (f'{name}: a {kind} source has no method of its own (each edge of its chain '
                    f"has one: tf_method, tf_edge_methods, or the configured source's); ask "
                    f'get_pose for a method to use it on every edge'), value
        return (f'{name}: a {kind} source has no clock of its own (a configured source on its '
                f'chain takes its own time_offset_s)'), value
    if field_name not in allowed:
        return (f'{name} cannot change while the node runs (it sets up subscriptions, '
                f'publishers or timers); restart the node. Changeable: '
                f'{", ".join(sorted(allowed))}'), value
    try:
        return '', check_value(spec, value)
    except ConfigError as err:
        return str(err), value


class RuntimeParameters:
    """
    Take parameter changes while the node runs (``add_on_set_parameters_callback``).

    A change set is checked whole first: one refused value refuses them all, with its reason.
    Accepted values replace the node's configuration; a source's change rebuilds its splines on
    the next query (a new ``time_offset_s`` first moves its held samples by the change, see
    :meth:`SourceState.reconfigure`), an output's or a trigger's applies from its next message.

    Parameters
    ----------
    store : SourceStore
    node : PoseInterpNode
        Its ``config`` is replaced; gives the lock and the throttle.
    outputs, triggers : sequences of objects with a ``config``
        The running rate outputs and triggers, whose ``config`` is replaced.
    """

    def __init__(self, store: SourceStore, node, *, outputs: Sequence, triggers: Sequence
                 ) -> None:
        self._store = store
        self._node = node
        self._live = (('outputs', outputs), ('triggers', triggers))
        node.add_on_set_parameters_callback(self._on_set)

    def _on_set(self, params) -> SetParametersResult:
        try:
            with self._node.lock:
                changes = []
                for param in params:
                    reason, value = check_runtime_change(self._node.config, param.name,
                                                         param.value)
                    if not reason:
                        reason = self._time_offset_problem(param.name, value)
                    if reason:
                        return SetParametersResult(successful=False, reason=reason)
                    changes.append((param.name, value))
                for name, value in changes:
                    self._apply(name, value)
                return SetParametersResult(successful=True)
        except Exception as err:  # never into the executor: the change is refused instead
            return SetParametersResult(successful=False, reason=f'internal error: {err!r}')

    def _time_offset_problem(self, name: str, value: Any) -> str:
        """Why a source's new ``time_offset_s`` cannot move its held samples (or ``''``)."""
        prefix, _, field_name = name.rpartition('.')
        if field_name != 'time_offset_s' or prefix not in self._store:
            return ''
        return self._store[prefix].time_offset_problem(int(round(value * 1e9)))

    def _replace_item(self, group: str, new):
        """Put ``new`` in place of its namesake in ``node.config.<group>``; returns ``new``."""
        node = self._node
        items = getattr(node.config, group)
        node.config = replace(node.config, **{group: tuple(
            new if item.name == new.name else item for item in items)})
        return new

    def _apply(self, name: str, value: Any) -> None:
        """Put a checked value (``check_runtime_change``'s) into the running configuration."""
        if name == 'use_sim_time':
            return
        node = self._node
        prefix, _, field_name = name.rpartition('.')
        if not prefix:
            node.config = replace(node.config, **{name: value})
            node.throttle.period_s = node.config.warn_throttle_s
            self._store.set_limits(SampleLimits.of(node.config))
        elif prefix in self._store:
            state = self._store[prefix]
            moved = state.reconfigure(self._replace_item(
                'sources', replace(state.config, **{field_name: value}).validate()))
            if moved:
                node.get_logger().info(f'source {prefix!r}: moved its {moved} held samples '
                                       f'to the new time offset')
        else:
            for group, live in self._live:
                for item in live:
                    if item.config.name == prefix:
                        item.config = self._replace_item(
                            group, replace(item.config, **{field_name: value}))
        node.get_logger().info(f'parameter {name} set to {value!r}')
