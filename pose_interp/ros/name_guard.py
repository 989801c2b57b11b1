"""
One node per name: a second ``pose_interp_node`` with the same fully qualified name is refused.

ROS 2 does not stop two nodes from taking the same name; both then serve ``~/get_pose`` and a
client's calls go to either in turn (measured: four identical calls gave NO_DATA three times
and OK once, the fed node answering once).

The graph alone cannot tell a live namesake from a dead one: a node killed with SIGKILL stays
in discovery until its lease runs out (about 20 s with Fast DDS), and a restarted node must not
refuse to start because of its own ghost. So each node publishes a token (host, process id,
start time) on the hidden, transient-local topic ``~/_instance`` and listens there: only a live
process can deliver its token to a late subscriber. A node that hears another token within its
first ``REFUSE_WITHIN_S`` (longer, up to ``REFUSE_WITHIN_MAX_S``, while the graph shows a token
publisher it has not heard yet: discovery took over 2 s here under load) is the newcomer and
stops with a configuration error (``main`` exits 1 with one line); after that window it only
warns, throttled, since it is the one serving.
Two nodes started within the same moment may both stop; the error says what to do.
"""

from __future__ import annotations

import os
import socket
import time

from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from pose_interp.core.errors import ConfigError

#: The hidden topic (relative to the node's name) on which namesakes hear each other.
INSTANCE_TOPIC = '~/_instance'
#: A node that hears another of its name this soon (s) after its start is the newcomer.
REFUSE_WITHIN_S = 10.0
#: While the graph shows another publisher of the token that has not been heard yet (a live
#: namesake not yet matched, or a dead one's ghost), the window stays open up to this long (s).
REFUSE_WITHIN_MAX_S = 20.0
#: How often (s) the newcomer window is checked for closing.
CHECK_PERIOD_S = 0.25
#: The late warning is repeated at most this often (s).
WARN_EVERY_S = 30.0

_INSTANCE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)


class DuplicateNodeNameError(ConfigError):
    """Another live node of the same fully qualified name is running."""


class NameGuard:
    """
    Refuse to be the second live node of a name; warn when a second one appears later.

    Parameters
    ----------
    node : rclpy.node.Node
        Spun by an executor: the subscription and the timer run there (the timer on the steady
        clock, so that simulated time without ``/clock`` does not keep the window open).
    refuse_within_s : float
        The newcomer window; ``0`` only warns.
    """

    def __init__(self, node, refuse_within_s: float = REFUSE_WITHIN_S) -> None:
        self._node = node
        self._started = time.monotonic()
        self._refuse_within_s = refuse_within_s
        self._warned_at: float | None = None
        self.token = f'{socket.gethostname()} pid {os.getpid()} started {time.time_ns()}'
        #: Tokens of other live nodes of this name heard so far.
        self.others: set[str] = set()
        self._pub = node.create_publisher(String, INSTANCE_TOPIC, _INSTANCE_QOS)
        self._pub.publish(String(data=self.token))
        self._sub = node.create_subscription(String, INSTANCE_TOPIC, self._heard, _INSTANCE_QOS)
        self._timer = node.create_timer(CHECK_PERIOD_S, self._close_window,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._window_open = refuse_within_s > 0

    @property
    def fq_name(self) -> str:
        return self._node.get_fully_qualified_name()

    def _close_window(self) -> None:
        age_s = time.monotonic() - self._started
        if age_s < self._refuse_within_s:
            return
        # Discovery on a loaded machine took over 2 s here: a namesake in the graph that has
        # not delivered its token yet keeps the window open, a ghost only until the cap.
        unheard = self._node.count_publishers(self._pub.topic_name) > 1 + len(self.others)
        if unheard and age_s < REFUSE_WITHIN_MAX_S:
            return
        self._window_open = False
        self._node.destroy_timer(self._timer)

    def _heard(self, msg: String) -> None:
        if msg.data == self.token:
            return
        self.others.add(msg.data)
        if self._window_open:
            raise DuplicateNodeNameError(
                f'another node named {self.fq_name!r} is already running ({msg.data}); ROS 2 '
                f'would let both answer ~/get_pose in turn. Stop it, or start this one under '
                f'another name (--ros-args -r __node:=<name>) or namespace (-r __ns:=/<ns>)')
        now = time.monotonic()
        if self._warned_at is None or now - self._warned_at >= WARN_EVERY_S:
            self._warned_at = now
            self._node.get_logger().warning(
                f'another node named {self.fq_name!r} started ({msg.data}): clients of '
                f'~/get_pose may reach either node; it should stop by itself, if not rename '
                f'one (-r __node:=<name>)')
