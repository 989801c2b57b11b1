"""
One node per name: a second ``pose_interp_node`` with the same fully qualified name is refused.

ROS 2 does not stop two nodes from taking the same name; both then serve ``~/get_pose`` and a
client's calls go to either in turn (measured: four identical calls gave NO_DATA three times
and OK once, the fed node answering once).

The graph alone cannot tell a live namesake from a dead one: a node killed with SIGKILL stays
in discovery until its lease runs out (about 20 s with Fast DDS), and a restarted node must not
refuse to start because of its own ghost. So each node publishes a token (its start time, host
and process id) on the hidden, transient-local topic ``~/_instance`` and listens there: only a
live process can deliver its token to a late subscriber. Of two namesakes that hear each other,
the one that started later stops with a configuration error (``main`` exits 1 with one line)
and the elder, which is the one already serving, logs a warning. Both compare the same two
tokens, so exactly one stops, whatever their clocks (equal start times: the larger token).
"""

from __future__ import annotations

import os
import socket
import time

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from pose_interp.core.errors import ConfigError

#: The hidden topic (relative to the node's name) on which namesakes hear each other.
INSTANCE_TOPIC = '~/_instance'
#: The elder's warning is repeated at most this often (s).
WARN_EVERY_S = 30.0

_INSTANCE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)


class DuplicateNodeNameError(ConfigError):
    """Another live node of the same fully qualified name started before this one."""


def make_token(start_ns: int) -> str:
    """``'<start_ns> <host> pid <pid>'``: sorts by start time first."""
    return f'{start_ns:020d} {socket.gethostname()} pid {os.getpid()}'


def started_before(token_a: str, token_b: str) -> bool:
    """Whether the node of ``token_a`` is the elder of the two (ties: the smaller token)."""
    return token_a < token_b


class NameGuard:
    """
    Stop if a live namesake started earlier; warn (throttled) when a younger one appears.

    Parameters
    ----------
    node : rclpy.node.Node
        Spun by an executor: the token subscription's callback raises
        :class:`DuplicateNodeNameError` out of the spin (``main`` turns it into exit 1).
    """

    def __init__(self, node) -> None:
        self._node = node
        self._warned_at: float | None = None
        self.token = make_token(time.time_ns())
        #: Tokens of other live nodes of this name heard so far.
        self.others: set[str] = set()
        self._pub = node.create_publisher(String, INSTANCE_TOPIC, _INSTANCE_QOS)
        self._pub.publish(String(data=self.token))
        self._sub = node.create_subscription(String, INSTANCE_TOPIC, self._heard, _INSTANCE_QOS)

    @property
    def fq_name(self) -> str:
        return self._node.get_fully_qualified_name()

    def _heard(self, msg: String) -> None:
        other = msg.data
        if other == self.token:
            return
        self.others.add(other)
        if started_before(other, self.token):
            raise DuplicateNodeNameError(
                f'another node named {self.fq_name!r} is already running (started {other}); '
                f'ROS 2 would let both answer ~/get_pose in turn. Stop it, or start this one '
                f'under another name (--ros-args -r __node:=<name>) or namespace '
                f'(-r __ns:=/<ns>)')
        now = time.monotonic()
        if self._warned_at is None or now - self._warned_at >= WARN_EVERY_S:
            self._warned_at = now
            self._node.get_logger().warning(
                f'another node named {self.fq_name!r} started after this one ({other}): it '
                f'should stop by itself; if not, clients of ~/get_pose may reach either node')
