"""
``pose-interp call``: ask a running pose_interp node over DDS, without a ``ros2`` command.

The pip setup has no ``ros2 service call``; this command calls the node's services with
:class:`pose_interp.ros.client.PoseInterpClient` in a private rclpy context, honouring
``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE`` as any ROS process does. Waiting for the
node is bounded (``--timeout``): no node is one line and exit status 3.

Each service is one :class:`Operation` in ``OPERATIONS``: its service name, how to build its
request from the arguments and how to show its answer. ``get_poses`` (the packed variant of
``get_pose``, docs/packed-service.md) prints the same table and JSON as ``get_pose``; a node that
does not offer it (an older one) is refused with one line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from typing import Callable

from pose_interp.cli import common
from pose_interp.io.at_units import AT_UNITS
from pose_interp.io.errors import InputFileError

HELP = "call a running node's services over DDS (get_pose, get_poses, get_average, reset)"
EPILOG = """\
examples:
  pose-interp call get_pose --source odom --at 1502792600.5 1502792600.6
  pose-interp call get_pose --source odom --at 1502792600500000000 --json
  pose-interp call get_poses --source odom --at 1502792600.5 1502792600.6 --twist
  pose-interp call get_pose --source amcl --at 1502792600.5 --covariance --json
  pose-interp call get_average --source odom --at 1502792600.0 1502792601.0 --method l1
  pose-interp call reset
  ROS_DOMAIN_ID=7 pose-interp call get_pose --source pose --at 12.5 --node /robot1/pose_interp

--at: the rule of interpolate --at: a token with a decimal point or an exponent is seconds, a
bare integer nanoseconds, unless nanoseconds miss the source's data (every stamp OUT_OF_RANGE)
while another unit fits it: then it refuses, naming the --at-unit {s,ms,us} to pass.
get_pose and get_average send stamps as ROS Time: a negative stamp, or one past the int32
seconds (2147483647 s), is refused (get_poses takes int64 nanoseconds).
get_average takes one stamp (fuse the sources there) or a window START END.
--covariance: each pose's 6x6 covariance (x y z rot_x rot_y rot_z, row-major); JSON gives 36
values a pose, null where the node has none (the source carries none, or no pose there).
exit status: 0 answered (every stamp served), 1 answered but some stamps not served,
             2 bad arguments or the node refused the request (its message is printed),
             3 no node answers within --timeout (or it lacks the service)
"""
EXIT_UNAVAILABLE = 3
DEFAULT_NODE = '/pose_interp'
DEFAULT_TIMEOUT_S = 5.0
# Once the node is seen (its get_pose is ready), how long its other services may take to show.
SERVICE_GRACE_S = 1.0


@dataclasses.dataclass(frozen=True)
class Operation:
    """
    One service of the node as a ``call`` verb.

    Attributes
    ----------
    service : str
        Name under the node (``get_pose``).
    client : callable
        ``(PoseInterpClient, args) -> rclpy client``.
    request : callable
        ``(args) -> request``.
    show : callable
        ``(args, response) -> exit status``, printing the answer.
    """

    service: str
    client: Callable
    request: Callable
    show: Callable


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add this command's parser to ``subparsers``; returns it."""
    parser = common.add_command_parser(subparsers, 'call', HELP, EPILOG)
    parser.add_argument('operation', choices=tuple(OPERATIONS), metavar='SERVICE',
                        help=', '.join(OPERATIONS))
    parser.add_argument('--source', nargs='+', metavar='NAME', default=[],
                        help='configured source name (get_average: one or more)')
    parser.add_argument('--at', nargs='+', metavar='STAMP', default=[],
                        help='stamps (get_average: one stamp, or START END)')
    parser.add_argument('--at-unit', choices=AT_UNITS, default='auto',
                        help='unit of the --at stamps (default auto: decimal text is seconds, '
                             "integers nanoseconds unless that misses the source's data)")
    parser.add_argument('--method', default='',
                        help="interpolation or averaging method (default: the node's)")
    parser.add_argument('--twist', action='store_true',
                        help='get_pose, get_poses: also ask for velocities')
    parser.add_argument('--covariance', action='store_true',
                        help="get_pose, get_poses: also ask for each pose's covariance")
    parser.add_argument('--node', default=DEFAULT_NODE,
                        help=f'fully qualified node name (default {DEFAULT_NODE})')
    parser.add_argument('--timeout', type=float, default=DEFAULT_TIMEOUT_S, metavar='S',
                        help=f'wait at most S seconds for the node and for its answer '
                             f'(default {DEFAULT_TIMEOUT_S})')
    parser.add_argument('--json', action='store_true', help='print JSON')
    parser.set_defaults(run=run)
    return parser


def _stamps(args: argparse.Namespace) -> list[int]:
    from pose_interp.io.at_units import stamps_from_tokens

    return stamps_from_tokens(args.at, getattr(args, 'at_unit', 'auto'))


def _check_sendable(args: argparse.Namespace) -> None:
    """get_pose and get_average carry ROS Time: a stamp it cannot hold is refused, not wrapped."""
    from pose_interp.ros.conversions import time_problem

    if args.operation not in ('get_pose', 'get_average'):
        return
    for token, t in zip(args.at, _stamps(args)):
        problem = time_problem(t)
        if problem:
            extra = ' (get_poses takes int64 nanoseconds)' if args.operation == 'get_pose' else ''
            raise InputFileError(f'--at {token!r}: {problem}{extra}')


def _check(args: argparse.Namespace) -> None:
    if not args.timeout > 0:
        raise InputFileError(f'--timeout must be a positive number of seconds, got '
                             f'{args.timeout}')
    op = args.operation
    if op in ('get_pose', 'get_poses'):
        if len(args.source) != 1:
            raise InputFileError(f'{op} needs one --source NAME, got {len(args.source)}')
        if not args.at:
            raise InputFileError(f'{op} needs --at STAMP [STAMP ...]')
    elif op == 'get_average':
        if not args.source:
            raise InputFileError('get_average needs --source NAME [NAME ...]')
        if len(args.at) not in (1, 2):
            raise InputFileError(f'get_average needs --at STAMP or --at START END, got '
                                 f'{len(args.at)} stamps')
    elif args.source or args.at:
        raise InputFileError('reset takes no --source or --at')
    if args.covariance and op not in ('get_pose', 'get_poses'):
        raise InputFileError(f'--covariance is for get_pose and get_poses, not {op}')
    _stamps(args)


def _domain_text() -> str:
    return (f'ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID", "0")}, '
            f'ROS_AUTOMATIC_DISCOVERY_RANGE='
            f'{os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")}')


def run(args: argparse.Namespace) -> int:
    """Run the command; returns the exit status."""
    _check(args)
    operation = OPERATIONS[args.operation]
    try:
        _check_sendable(args)
    except ImportError as err:
        raise InputFileError(f'call needs rclpy and pose_interp_interfaces ({err}); run make '
                             f'setup') from err
    try:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        from pose_interp.ros.client import PoseInterpClient, ServiceTimeoutError, wait_for
        from pose_interp.ros.client import call as call_service
    except ImportError as err:
        raise InputFileError(f'call needs rclpy and pose_interp_interfaces ({err}); run make '
                             f'setup') from err
    context = Context()
    # Not sys.argv: the command's own arguments are no ROS arguments.
    rclpy.init(args=[common.PROG], context=context)
    node = executor = None
    try:
        node = rclpy.create_node(f'pose_interp_call_{os.getpid()}', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        client = PoseInterpClient(node, executor, node_name=args.node)
        deadline = time.monotonic() + args.timeout
        try:
            wait_for(executor, client.get_pose_client.service_is_ready, args.timeout, '')
        except ServiceTimeoutError:
            common.say(f'error: no pose_interp node answers at {args.node} within '
                       f'{args.timeout} s ({_domain_text()})')
            return EXIT_UNAVAILABLE
        service = operation.client(client, args)
        if service is None:
            common.say(f'error: the node has no {args.operation} service')
            return EXIT_UNAVAILABLE
        try:
            wait_for(executor, service.service_is_ready,
                     max(deadline - time.monotonic(), SERVICE_GRACE_S), '')
            response = call_service(executor, service, operation.request(args),
                                    max(deadline - time.monotonic(), SERVICE_GRACE_S))
        except ServiceTimeoutError:
            common.say(f'error: {args.node}/{operation.service} did not answer within '
                       f'{args.timeout} s')
            return EXIT_UNAVAILABLE
        unit = _other_unit(args, client, response)
        if unit is not None:
            common.say(f'error: --at: its integer stamps read as nanoseconds ({args.at[0]} ns, '
                       f'...) are nowhere near the data of {args.source[0]!r} (every one '
                       f'OUT_OF_RANGE) but fit it as {unit}: pass --at-unit {unit} (or '
                       f'--at-unit ns to keep nanoseconds)')
            return common.EXIT_BAD_INPUT
        return operation.show(args, response)
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def _answer_statuses(args: argparse.Namespace, response) -> list[int] | None:
    from pose_interp.ros import conversions as conv

    if args.operation == 'get_pose' and response.success:
        return [int(v) for v in response.status]
    if args.operation == 'get_poses' and response.success:
        return conv.uint8_values(response.status).tolist()
    return None


def _other_unit(args: argparse.Namespace, client, response) -> str | None:
    """
    ``--at-unit auto``'s rule (as ``interpolate --at``): the unit integer stamps fit, or None.

    Asked only when every stamp came back OUT_OF_RANGE: the node then serves the stamps read
    in each other unit (``get_poses``, which takes any int64 stamp) and a unit fits where at
    least half of them are served.
    """
    import numpy as np

    from pose_interp.core.status import EXTRAPOLATED, OK, OUT_OF_RANGE
    from pose_interp.io.at_units import other_unit
    from pose_interp.io.stamps import INT64_MAX, INT64_MIN
    from pose_interp.ros.client import ServiceTimeoutError

    if getattr(args, 'at_unit', 'auto') != 'auto':
        return None
    statuses = _answer_statuses(args, response)
    if not statuses or any(s != OUT_OF_RANGE for s in statuses):
        return None

    def served(scaled_ns: np.ndarray) -> np.ndarray:
        fits = (scaled_ns >= INT64_MIN) & (scaled_ns < INT64_MAX)
        t = np.where(fits, scaled_ns, 0).astype(np.int64)
        try:
            answer = client.get_poses(args.source[0], t, timeout_s=args.timeout)
        except ServiceTimeoutError:
            return np.zeros(t.shape, dtype=bool)
        if not answer.response.success:
            return np.zeros(t.shape, dtype=bool)
        return fits & ((answer.status == OK) | (answer.status == EXTRAPOLATED))

    return other_unit(args.at, served)


def _get_poses_client(client, args: argparse.Namespace):
    """The client of ``<node>/get_poses``, or None when the node does not offer it."""
    from pose_interp.ros.client import ServiceTimeoutError, wait_for

    name = f'{args.node}/get_poses'

    def offered() -> bool:
        return name in {n for n, _ in client.node.get_service_names_and_types()}

    try:
        wait_for(client.executor, offered, SERVICE_GRACE_S, name)
    except ServiceTimeoutError:  # absent after the grace: the caller says so
        return None
    return client.get_poses_client


def _get_pose_request(args: argparse.Namespace):
    from pose_interp_interfaces.srv import GetPose

    from pose_interp.ros import conversions as conv

    request = GetPose.Request(source=args.source[0], method=args.method,
                              with_twist=args.twist, with_covariance=args.covariance)
    request.stamps = [conv.ns_to_request_stamp(t) for t in _stamps(args)]
    return request


def _get_poses_request(args: argparse.Namespace):
    from pose_interp_interfaces.srv import GetPoses

    from pose_interp.ros import conversions as conv

    request = GetPoses.Request(source=args.source[0], method=args.method,
                               with_twist=args.twist, with_covariance=args.covariance)
    request.stamps_ns = conv.int64_sequence(_stamps(args))
    return request


def _get_average_request(args: argparse.Namespace):
    from pose_interp_interfaces.srv import GetAverage

    from pose_interp.ros import conversions as conv

    t = _stamps(args)
    request = GetAverage.Request(sources=list(args.source), method=args.method)
    request.start = conv.ns_to_request_stamp(t[0])
    request.end = conv.ns_to_request_stamp(t[-1])
    return request


def _reset_request(args: argparse.Namespace):
    from std_srvs.srv import Trigger

    return Trigger.Request()


def _refused(args: argparse.Namespace, response) -> int:
    common.say(f'error: {args.node}/{args.operation}: {" ".join(response.message.split())}')
    return common.EXIT_BAD_INPUT


def _pose_fields(t_ns: int, frame_id: str, p, q) -> dict:
    from pose_interp.io.stamps import seconds_text_from_ns

    return {'stamp': seconds_text_from_ns(t_ns), 't_ns': t_ns, 'frame_id': frame_id,
            'position_m': [float(v) for v in p], 'orientation_xyzw': [float(v) for v in q]}


def _pose_record(t_ns: int, status: int, frame_id: str, p, q) -> dict:
    from pose_interp.core.status import status_name

    record = _pose_fields(t_ns, frame_id, p, q)
    record.update({'status': status, 'status_name': status_name(status)})
    return record


def _show_get_pose(args: argparse.Namespace, response) -> int:
    from pose_interp.ros import conversions as conv

    if not response.success:
        return _refused(args, response)
    t = _stamps(args)
    rows = [_pose_record(ti, int(s), m.header.frame_id, *conv.pose_tuple(m.pose))
            for ti, s, m in zip(t, response.status, response.poses)]
    for row, twist in zip(rows, response.twists):
        row['linear_mps'] = [twist.linear.x, twist.linear.y, twist.linear.z]
        row['angular_radps'] = [twist.angular.x, twist.angular.y, twist.angular.z]
    _add_covariances(args, rows, response)
    return _show_poses(args, rows, response.message)


def _show_get_poses(args: argparse.Namespace, response) -> int:
    from pose_interp.ros import conversions as conv

    if not response.success:
        return _refused(args, response)
    t = _stamps(args)
    p = conv.float64_rows(response.positions, 3).tolist()
    q = conv.float64_rows(response.orientations, 4).tolist()
    rows = [_pose_record(ti, int(s), response.frame_id, pi, qi)
            for ti, s, pi, qi in zip(t, conv.uint8_values(response.status).tolist(), p, q)]
    if args.twist:
        v = conv.float64_rows(response.linear, 3).tolist()
        w = conv.float64_rows(response.angular, 3).tolist()
        for row, vi, wi in zip(rows, v, w):
            row['linear_mps'], row['angular_radps'] = vi, wi
    _add_covariances(args, rows, response)
    return _show_poses(args, rows, response.message)


def _add_covariances(args: argparse.Namespace, rows: list[dict], response) -> None:
    """``row['covariance']``: 36 floats, None for NaN (JSON has no NaN), or None for none."""
    if not args.covariance:
        return
    from pose_interp.ros.client import covariance_rows

    cov = covariance_rows(response.covariances)
    if cov.shape[0] != len(rows):
        raise InputFileError(f'{args.node}/{args.operation}: {cov.shape[0]} covariances for '
                             f'{len(rows)} stamps; does the node know with_covariance?')
    for row, c in zip(rows, cov.reshape(-1, 36).tolist()):
        row['covariance'] = None if all(v != v for v in c) else [
            None if v != v else v for v in c]


def _show_poses(args: argparse.Namespace, rows: list[dict], message: str) -> int:
    """Print ``get_pose``'s or ``get_poses``' rows (the same form for both); the exit status."""
    from pose_interp.core.status import EXTRAPOLATED, OK

    if args.json:
        print(common.json_text({'service': f'{args.node}/{args.operation}',
                                'source': args.source[0], 'message': message, 'poses': rows}))
    else:
        twist = args.twist
        print(f'{"stamp":<21} {"status":<12} {"x":>11} {"y":>11} {"z":>11} {"qx":>9} {"qy":>9} '
              f'{"qz":>9} {"qw":>9}' + (f' {"vx":>9} {"vy":>9} {"vz":>9} {"wx":>9} {"wy":>9} '
                                        f'{"wz":>9}' if twist else ''))
        for row in rows:
            x, y, z = row['position_m']
            qx, qy, qz, qw = row['orientation_xyzw']
            tail = ''
            if twist and 'linear_mps' in row:
                tail = ''.join(f' {v:>9.4f}' for v in (*row['linear_mps'],
                                                        *row['angular_radps']))
            print(f'{row["stamp"]:<21} {row["status_name"]:<12} {x:>11.4f} {y:>11.4f} '
                  f'{z:>11.4f} {qx:>9.5f} {qy:>9.5f} {qz:>9.5f} {qw:>9.5f}{tail}')
        if args.covariance:
            _print_covariances(rows)
        if message:
            common.say(f'{args.node}/{args.operation}: {message}')
    served = all(r['status'] in (OK, EXTRAPOLATED) for r in rows)
    return common.EXIT_OK if served else common.EXIT_PARTIAL


def _print_covariances(rows: list[dict]) -> None:
    """Each pose's 6x6 covariance under the table, ``none`` where the node has none."""
    print('covariance (x y z rot_x rot_y rot_z; m^2, m rad, rad^2):')
    for row in rows:
        cov = row['covariance']
        if cov is None:
            print(f'{row["stamp"]:<21} none')
            continue
        print(row['stamp'])
        for i in range(6):
            print('  ' + ' '.join('nan'.rjust(12) if v is None else f'{v:>12.5g}'
                                  for v in cov[6 * i:6 * i + 6]))


def _show_get_average(args: argparse.Namespace, response) -> int:
    if not response.success:
        return _refused(args, response)
    from pose_interp.io.stamps import seconds_text_from_ns
    from pose_interp.ros import conversions as conv

    t = _stamps(args)
    record = _pose_fields(t[0], response.pose.header.frame_id,
                          *conv.pose_tuple(response.pose.pose.pose))
    record.update({'end': seconds_text_from_ns(t[-1]),
                   'sources': list(args.source), 'samples_used': int(response.samples_used),
                   'outliers': int(response.outliers),
                   'covariance': [float(v) for v in response.pose.pose.covariance]})
    if args.json:
        print(common.json_text(record))
        return common.EXIT_OK
    x, y, z = record['position_m']
    print(f'window:      {record["stamp"]} .. {record["end"]} s')
    print(f'position:    {x:.4f} {y:.4f} {z:.4f} m')
    print('orientation: ' + ' '.join(f'{v:.5f}' for v in record['orientation_xyzw']) + ' (xyzw)')
    print(f'samples:     {record["samples_used"]} used, {record["outliers"]} outliers')
    return common.EXIT_OK


def _show_reset(args: argparse.Namespace, response) -> int:
    if not response.success:
        return _refused(args, response)
    if args.json:
        print(json.dumps({'service': f'{args.node}/reset', 'success': True,
                          'message': response.message}))
    else:
        print(f'{args.node}/reset: {response.message or "done"}')
    return common.EXIT_OK


OPERATIONS = {
    'get_pose': Operation('get_pose', lambda c, a: c.get_pose_client, _get_pose_request,
                          _show_get_pose),
    'get_poses': Operation('get_poses', _get_poses_client, _get_poses_request,
                           _show_get_poses),
    'get_average': Operation('get_average', lambda c, a: c.get_average_client,
                             _get_average_request, _show_get_average),
    'reset': Operation('reset', lambda c, a: c.reset_client, _reset_request, _show_reset),
}
