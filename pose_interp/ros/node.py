"""
The pose_interp node: sparse pose topics in, poses and averages at any stamp out.

Started as ``ros2 run pose_interp pose_interp_node --ros-args --params-file <file>`` (or
``.venv/bin/pose_interp_node`` in a pip environment, or ``python -m pose_interp.ros.node``). The
node is thin: it declares its parameters, keeps a :class:`~pose_interp.store.SourceStore` (one
``SourceState`` per configured source, each holding a core ``PoseSpline``), and assembles the
parts that each take the store and the node, as tf2_ros's ``TransformListener(buffer, node)``
takes a buffer:

- :mod:`~pose_interp.ros.subscriptions`: each source's topic (``TF`` sources, and ``chain``
  sources that need TF edges: ``/tf`` and ``/tf_static`` into the TF tree of
  :mod:`~pose_interp.frame_views`), and backward clock jumps;
- :mod:`~pose_interp.ros.services`: ``~/get_pose`` (GetPose), ``~/get_average`` (GetAverage),
  ``~/reset`` (std_srvs/Trigger);
- :mod:`~pose_interp.ros.outputs`: each rate output's ``PoseStamped`` (``~/<output>/pose``),
  optional ``TwistStamped`` (``~/<output>/twist``) and ``/tf``;
- :mod:`~pose_interp.ros.triggers`: each trigger's topic and ``~/<trigger>/pose``;
- :mod:`~pose_interp.ros.diagnostics`: ``/diagnostics``;
- :mod:`~pose_interp.ros.parameters`: the declarations and the changes made while running.

``~`` is the node's name, ``/pose_interp`` by default. No error escapes a callback.
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from pose_interp.config import DEFAULT_NODE_NAME, NodeConfig
from pose_interp.core.errors import ConfigError
from pose_interp.frame_views import TfLimits, views_factory
from pose_interp.ros.callbacks import Throttle
from pose_interp.ros.diagnostics import Diagnostics
from pose_interp.ros.name_guard import NameGuard
from pose_interp.ros.outputs import RateOutputs
from pose_interp.ros.parameters import RuntimeParameters, declare_parameters
from pose_interp.ros.sample_loop import SampleThread
from pose_interp.ros.service_loop import SWITCH_INTERVAL_S, ServiceThread
from pose_interp.ros.services import PoseServices
from pose_interp.ros.subscriptions import SampleSubscriptions
from pose_interp.ros.triggers import Triggers
from pose_interp.store import SourceStore
from pose_interp.time_policy import SampleLimits


class PoseInterpNode(Node):
    """
    The node: its configuration, its sources, and the parts that serve them.

    Parameters
    ----------
    node_name : str
        Defaults to ``pose_interp``.
    own_services : bool
        Create the services on this node (``main`` puts them on a node of their own instead).
    own_samples : bool
        Create the sources' subscriptions on this node (``main`` puts them on a node of their
        own, taken by :class:`~pose_interp.ros.sample_loop.SampleThread`, instead).
    **kwargs
        Passed to ``rclpy.node.Node`` (``context``, ``parameter_overrides``, ``namespace``, ...).

    Attributes
    ----------
    config : NodeConfig
        The running configuration (runtime parameter changes replace it).
    sources : SourceStore
        The sources by name.
    lock : threading.RLock
        Taken by every callback that reads or changes the sources (the services may run on
        another thread).
    throttle : Throttle
        Throttled warnings, shared by the parts.

    Raises
    ------
    ConfigError
        When a parameter has a wrong type or value (the message names it).
    """

    def __init__(self, node_name: str = DEFAULT_NODE_NAME, *, own_services: bool = True,
                 own_samples: bool = True, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.lock = threading.RLock()
        self.config: NodeConfig = declare_parameters(self)
        self.throttle = Throttle(self.get_logger(), self.config.warn_throttle_s)
        self.sources = SourceStore(self.config.sources, views=views_factory(
            self.config.tf_method, self.config.tf_edge_methods, TfLimits(
                self.config.tf_max_frames, self.config.tf_max_new_frames_per_message,
                self.config.tf_forget_after_s)),
            limits=SampleLimits.of(self.config))
        self.triggers = Triggers(self.sources, self)
        self.inputs = SampleSubscriptions(self.sources, self,
                                          on_sample=self.triggers.source_updated,
                                          subscribe=own_samples)
        self.outputs = RateOutputs(self.sources, self)
        self.diagnostics = Diagnostics(self.sources, self, self.triggers, lost=self.inputs.lost,
                                       outputs=self.outputs.items)
        self.pose_services = PoseServices(self.sources, self, on_reset=self._on_reset)
        self.diagnostics.requests = self.pose_services.ledger
        if own_services:
            self.pose_services.serve_on(self)
        self.runtime_parameters = RuntimeParameters(
            self.sources, self, outputs=self.outputs.items, triggers=self.triggers.items)
        self.get_logger().info(
            f'sources: {", ".join(s.status_text() for s in self.sources.values()) or "(none)"}; '
            f'services {self.get_fully_qualified_name()}/get_pose, get_poses, get_average, reset')
        if not len(self.sources):
            self.get_logger().warning(
                'no sources configured: the node serves nothing (set the "sources" parameter '
                'in a --params-file, see config/pose_interp.yaml)')

    def _on_reset(self) -> None:
        """After ``reset`` cleared the sources: triggers, outputs and counting start afresh."""
        self.triggers.drop_pending()
        self.outputs.reset()
        self.inputs.reset_accounting()

    def serve_on(self, host: Node) -> None:
        """Create the three services on ``host``, named under this node (``<node>/get_pose``)."""
        self.pose_services.serve_on(host)


def missing_params_files(argv) -> list[str]:
    """The ``--params-file`` paths on a command line that name no readable file."""
    argv = list(argv)
    return [path for flag, path in zip(argv, argv[1:])
            if flag == '--params-file' and not os.path.isfile(path)]


def main(args=None) -> int:
    """Run the node until SIGINT/SIGTERM; exit code 1 with one line for a bad configuration."""
    missing = missing_params_files(sys.argv if args is None else args)
    if missing:
        print(f'pose_interp_node: --params-file {missing[0]!r}: no such file', file=sys.stderr)
        return 1
    try:
        rclpy.init(args=args)
    except RuntimeError as err:  # rcl's RCLError for a command line it refuses: one line
        print(f'pose_interp_node: cannot start: {str(err).splitlines()[0]}', file=sys.stderr)
        return 1
    node = services = samples = None
    try:
        node = PoseInterpNode(own_services=False, own_samples=False)
        # A second node of this name would answer every other call (ros/name_guard.py).
        NameGuard(node)
        # The services on a node of their own, served from their own thread by a wait set that
        # holds only them: they answer without waiting behind the subscriptions and timers.
        services = ServiceThread(node)
        # a one-stamp request takes the GIL back several times beside a large one's work
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        if node.get_parameter('use_sim_time').value:
            # On simulated time the samples stay with /clock, on the executor: taken on a thread
            # of their own, a bag played at 50x got ahead of the clock the executor had read
            # by more than max_ahead_s (test_replay: 13 samples dropped as ahead_of_clock).
            node.inputs.subscribe_on(node)
        else:
            # The same for the sources' subscriptions: a wake-up per sample costs only them,
            # not a rebuild of the executor's wait set from every entity of the node.
            # /tf with them: a message of thousands of transforms is taken in steps that let go
            # of the lock (ros/subscriptions.py), and costs O(1) a transform. (On a thread and a
            # host node of its own, a second node of the same name intermittently missed the
            # first one's name-guard token and kept running: test_node_process.)
            samples = SampleThread(node)
        # Everything made so far (imported modules, the node) lives as long as the process:
        # frozen, the collector's full passes skip it instead of landing inside whichever
        # service call triggers one (the get_pose tail that benchmarks/bench_node.py prints).
        gc.freeze()
        if samples is not None:
            samples.start()
        services.start()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as err:
        print(f'pose_interp_node: configuration error: {err}', file=sys.stderr)
        return 1
    except Exception:
        # A signal can shut the context down while the executor builds its wait set (rclpy
        # 7.1.6 then raises RCLError): that is a normal stop, not a crash.
        if rclpy.ok():
            raise
    finally:
        # A SIGINT's Python handler can run late, after the executor returned on the context
        # shutdown that rclpy's own handler made first: it would raise KeyboardInterrupt in the
        # middle of the joins below (bench_node saw an exit by SIGINT, -2, with a traceback).
        # The node is stopping anyway: from here on SIGINT is ignored.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if samples is not None:
            samples.stop()  # before the shutdown, as the services
        if services is not None:
            services.stop()  # before the shutdown: an occasional abort otherwise
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
