"""
``pose-interp play``: publish a bag's messages on their topics with their recorded timing.

There is no ``ros2 bag`` in pip environments; this player is enough to feed a live node. The
bag's CDR bytes are published as they are (ROS 1 messages are converted to CDR first), so no
message is rebuilt. With ``--clock``, ``rosgraph_msgs/Clock`` on ``/clock`` carries the bag's log
time (``ros2 bag play --clock`` does the same), so nodes with ``use_sim_time`` follow the bag.
"""

from __future__ import annotations

import argparse
import importlib
import time

from pose_interp.cli import common, progress
from pose_interp.io.errors import InputFileError, TopicError
from pose_interp.io.stamps import NS_PER_S

HELP = 'publish a bag on its topics with the recorded timing (and /clock)'
EPILOG = """\
examples:
  pose-interp play nav2_turtlebot.mcap --clock
  pose-interp play ROS_example.bag --topics groundtruth ORB-SLAM --remap ORB-SLAM:=orb_slam \
      --rate 10 --clock
  pose-interp play tf_example --loop
  pose-interp play ROS_example.bag --remap ORB-SLAM:=orb_slam S-PTAM:=s_ptam --clock

Messages go out on the bag's topic names (a name without a leading '/' is published as is,
which ROS resolves relative to the node namespace '/'). /tf_static and topics recorded with
transient-local durability are offered transient-local, so late subscribers still get them.
"""
CLOCK_TOPIC = '/clock'
DEFAULT_QOS_DEPTH = 1000
DEFAULT_START_DELAY_S = 1.0
DEFAULT_LINGER_S = 1.0
# Bound on the wait, after the last message, until every reliable subscriber has acknowledged
# everything: a subscriber slower than the bag keeps part of it in the publishers' history,
# which is gone once the player exits (and, lost after the last message it got, is not even
# counted as lost by that subscriber).
DEFAULT_ACK_TIMEOUT_S = 30.0
# Sleeps longer than this are cut in pieces so Ctrl-C is seen (and, after the last message,
# the last /clock is repeated at this period).
MAX_SLEEP_S = 0.1


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add this command's parser to ``subparsers``; returns it."""
    parser = common.add_command_parser(subparsers, 'play', HELP, EPILOG)
    parser.add_argument('input', metavar='BAG', help='rosbag2 (directory, .mcap, .db3) or ROS 1 '
                                                     '.bag')
    parser.add_argument('--topics', nargs='+', metavar='T', help='topics to play (default: all)')
    parser.add_argument('--remap', nargs='+', default=[], metavar='FROM:=TO',
                        help="publish bag topic FROM on TO (ROS 2 names cannot hold '-', "
                             'which ROS 1 bags may)')
    parser.add_argument('--rate', type=float, default=1.0, metavar='X',
                        help='speed factor (default 1.0; 2.0 plays twice as fast)')
    parser.add_argument('--clock', action='store_true',
                        help=f'publish rosgraph_msgs/Clock on {CLOCK_TOPIC} with the bag time')
    parser.add_argument('--loop', action='store_true', help='start again at the end (Ctrl-C '
                                                            'stops)')
    parser.add_argument('--max-loops', type=int, metavar='N',
                        help='with --loop: stop after N passes')
    parser.add_argument('--qos-depth', type=int, default=DEFAULT_QOS_DEPTH, metavar='N',
                        help=f'publisher history depth (reliable; default {DEFAULT_QOS_DEPTH})')
    parser.add_argument('--start-delay', type=float, default=DEFAULT_START_DELAY_S, metavar='S',
                        help='wait S seconds after creating publishers, for discovery '
                             f'(default {DEFAULT_START_DELAY_S})')
    parser.add_argument('--wait-subscribers', type=float, default=0.0, metavar='S',
                        help='before playing, wait up to S seconds until every played topic has '
                             'a subscriber (then --start-delay more)')
    parser.add_argument('--ack-timeout', type=float, default=DEFAULT_ACK_TIMEOUT_S,
                        metavar='S',
                        help='after the last message, wait up to S seconds until every reliable '
                             'subscriber has acknowledged every message (a slow subscriber '
                             'would lose the rest when the player exits; warns if not; '
                             f'default {DEFAULT_ACK_TIMEOUT_S:g})')
    parser.add_argument('--linger', type=float, default=DEFAULT_LINGER_S, metavar='S',
                        help=f'then keep the publishers S seconds more (best-effort subscribers '
                             f'have no acknowledgements; default {DEFAULT_LINGER_S})')
    parser.add_argument('--quiet', action='store_true', help='no summary or progress bar on '
                                                             'stderr')
    progress.add_arguments(parser, quiet=False)
    parser.set_defaults(run=run)
    return parser


def known_message_types() -> frozenset[str]:
    """
    The message types ``play`` may publish: those of the ROS 2 Jazzy message packages.

    The rosbags typestore of Jazzy (``Stores.ROS2_JAZZY``) lists them; a bag names its types
    itself, and importing whatever package it names would let a file choose the code that runs
    (``this/msg/Foo`` would import the module ``this``).
    """
    from rosbags.typesys import Stores, get_typestore

    return frozenset(get_typestore(Stores.ROS2_JAZZY).fielddefs)


def message_class(msgtype: str, known: frozenset[str] | None = None):
    """
    The Python class of ``pkg/msg/Name``, for a type of ``known`` (default: Jazzy's) only.

    Raises
    ------
    TopicError
        The type is not a known message type (nothing is imported then), or its package is not
        installed.
    """
    known = known_message_types() if known is None else known
    package, sep, name = msgtype.partition('/msg/')
    if msgtype not in known or not sep:
        raise TopicError(f'message type {msgtype!r} is not a ROS 2 Jazzy message type; play '
                         f'publishes only the types of the Jazzy message packages')
    try:
        return getattr(importlib.import_module(f'{package}.msg'), name)
    except (ImportError, AttributeError) as err:
        raise TopicError(f'message type {msgtype} is not installed in this environment '
                         f'({err})') from err


def parse_remaps(items: list[str]) -> dict[str, str]:
    """``['a:=b', ...]`` as ``{'a': 'b'}``; InputFileError naming a malformed item."""
    out = {}
    for item in items:
        source, sep, target = item.partition(':=')
        if not sep or not source or not target:
            raise InputFileError(f'--remap {item!r}: expected FROM:=TO')
        out[source] = target
    return out


def _check_args(args: argparse.Namespace) -> None:
    if not args.rate > 0:
        raise InputFileError(f'--rate must be positive, got {args.rate}')
    if args.max_loops is not None and args.max_loops < 1:
        raise InputFileError(f'--max-loops must be at least 1, got {args.max_loops}')
    if args.qos_depth < 1:
        raise InputFileError(f'--qos-depth must be at least 1, got {args.qos_depth}')
    if (args.start_delay < 0 or args.linger < 0 or args.wait_subscribers < 0
            or args.ack_timeout < 0):
        raise InputFileError('--start-delay, --linger, --wait-subscribers and --ack-timeout must '
                             'not be negative')


def run(args: argparse.Namespace) -> int:
    """Run the command; returns the exit status."""
    from pose_interp.io import bags

    _check_args(args)
    topics = bags.list_topics(args.input)
    latched = {t.topic for t in topics if t.latched}
    if args.topics:
        present = {t.topic for t in topics}
        chosen = []
        for name in args.topics:
            alt = _other_spelling(name)
            if name not in present and alt not in present:
                raise TopicError(f'{args.input}: no topic {name!r}; '
                                 f'{bags._describe_topics(topics)}')
            chosen.append(name if name in present else alt)
        topics = [t for t in topics if t.topic in chosen]
    classes = {}
    known = known_message_types()
    for info in topics:
        try:
            classes[info.topic] = message_class(info.msgtype, known)
        except TopicError as err:
            if args.topics:
                raise
            common.warn(f'skipping {info.topic}: {err}')
    if not classes:
        raise TopicError(f'{args.input}: no topic to play')
    clock_cls = None
    if args.clock:
        try:
            clock_cls = getattr(importlib.import_module('rosgraph_msgs.msg'), 'Clock')
        except (ImportError, AttributeError) as err:
            raise TopicError('--clock needs rosgraph_msgs, which is not installed in this '
                             f'environment ({err})') from err
    remaps = parse_remaps(args.remap)
    unknown = [name for name in remaps if name not in classes and name.lstrip('/') not in
               {t.lstrip('/') for t in classes}]
    if unknown:
        raise TopicError(f'{args.input}: --remap names topics not played: {", ".join(unknown)}')
    args.messages_per_pass = sum(t.count for t in topics if t.topic in classes)
    return _play(args, classes, clock_cls, remaps, latched)


def _other_spelling(topic: str) -> str:
    """The topic name with its leading '/' removed, or with one added (both name one topic)."""
    return topic[1:] if topic.startswith('/') else '/' + topic


def _remapped(topic: str, remaps: dict[str, str]) -> str:
    if topic in remaps:
        return remaps[topic]
    return remaps.get(_other_spelling(topic), topic)


def _play(args: argparse.Namespace, classes: dict, clock_cls, remaps: dict[str, str],
          latched: set[str]) -> int:
    import rclpy
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import DurabilityPolicy

    from pose_interp.io import bags
    from pose_interp.ros.qos import publisher_profile

    # Not args=None: rclpy would then parse sys.argv, where --remap's FROM:=TO items look like
    # (deprecated) ROS remapping rules and would be applied by rcl as well.
    rclpy.init(args=[common.PROG])
    node = None
    sent = 0
    passes = 0
    acked = ''
    try:
        node = rclpy.create_node('pose_interp_player')
        publishers = {}
        for topic, cls in classes.items():
            qos = publisher_profile(args.qos_depth)
            if topic in latched:
                # No named profile is transient-local at a chosen depth (tf_static_profile is
                # fixed at 100).
                qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
            name = _remapped(topic, remaps)
            try:
                publishers[topic] = node.create_publisher(cls, name, qos)
            except InvalidTopicNameException as err:
                raise TopicError(f'{args.input}: {name!r} is not a valid ROS 2 topic name; '
                                 f'publish it under another with --remap '
                                 f'{name}:=NEW_NAME') from err
        clock_pub = clock = None
        if clock_cls is not None:
            clock_pub = node.create_publisher(clock_cls, CLOCK_TOPIC, publisher_profile())
            # One message, refilled for each bag message (publish serialises it at once).
            clock = clock_cls()
        if args.wait_subscribers > 0:
            _wait_for_subscribers(publishers, args.wait_subscribers)
        _sleep(args.start_delay)
        while True:
            passes += 1
            start_wall = time.monotonic()
            first_log = None
            bar = common.Progress(getattr(args, 'messages_per_pass', 0), f'play pass {passes}',
                                  args=args, unit='msg', min_items=1)
            for message in bags.iter_cdr_messages(args.input, list(classes)):
                if first_log is None:
                    first_log = message.log_ns
                target = start_wall + (message.log_ns - first_log) / NS_PER_S / args.rate
                _sleep(target - time.monotonic())
                if clock_pub is not None:
                    clock.clock.sec, clock.clock.nanosec = divmod(message.log_ns, NS_PER_S)
                    clock_pub.publish(clock)
                publishers[message.topic].publish(message.cdr)
                sent += 1
                bar.update(bar.done + 1)
            bar.close()
            if not args.loop or (args.max_loops is not None and passes >= args.max_loops):
                break
        # The last /clock again while waiting: rclpy's /clock subscription is best effort and
        # one deep, so a subscriber that lost the last ones (a busy node) would keep a clock
        # short of the bag's end for good, and take the last samples as ahead of the clock.
        tick = None if clock_pub is None else (lambda: clock_pub.publish(clock))
        acked = _wait_for_acks(publishers, args.ack_timeout, remaps, tick)
        _sleep(args.linger, tick)
    except (KeyboardInterrupt, ExternalShutdownException):
        common.say('interrupted')
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if not args.quiet:
        common.say(f'{args.input}: published {sent} messages on {len(classes)} topics in '
                   f'{passes} pass(es)' + (' with /clock' if clock_cls is not None else '')
                   + acked)
    return common.EXIT_OK


def _wait_for_subscribers(publishers: dict, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    waiting = dict(publishers)
    while waiting and time.monotonic() < deadline:
        waiting = {t: p for t, p in waiting.items() if p.get_subscription_count() == 0}
        if waiting:
            time.sleep(MAX_SLEEP_S / 2)
    if waiting:
        common.warn(f'no subscriber after {timeout_s} s on {", ".join(sorted(waiting))}; '
                    f'playing anyway')


def _wait_for_acks(publishers: dict, timeout_s: float, remaps: dict[str, str],
                   tick=None) -> str:
    """
    Wait until the reliable subscribers acknowledged everything, up to ``timeout_s``.

    Returns the summary's note (``'; acknowledged after 2.3 s'``, ``''`` when nothing had to
    wait); warns, naming the topics, when the time ran out. ``tick`` is called every step.
    """
    from rclpy.duration import Duration

    start = time.monotonic()
    deadline = start + timeout_s
    step = Duration(nanoseconds=int(MAX_SLEEP_S * NS_PER_S))
    waiting = dict(publishers)
    while True:
        if tick is not None:
            tick()
        # In steps, so that Ctrl-C is seen (rclpy's wait does not return for it).
        waiting = {t: p for t, p in waiting.items() if not p.wait_for_all_acked(
            step if time.monotonic() < deadline else Duration(nanoseconds=0))}
        if not waiting or time.monotonic() >= deadline:
            break
    waited_s = time.monotonic() - start
    if waiting:
        names = ', '.join(sorted(_remapped(t, remaps) for t in waiting))
        common.warn(f'not every message was acknowledged by the subscribers of {names} within '
                    f'--ack-timeout {timeout_s:g} s; what they did not get is lost')
        return '; not all acknowledged'
    return f'; acknowledged after {waited_s:.1f} s' if waited_s >= MAX_SLEEP_S else ''


def _sleep(seconds: float, tick=None) -> None:
    while seconds > 0:
        if tick is not None:
            tick()
        step = min(seconds, MAX_SLEEP_S)
        time.sleep(step)
        seconds -= step
