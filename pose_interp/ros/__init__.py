"""
The ROS adapter of pose_interp: the node and its parts, message conversions, QoS, parameters.

Everything that imports rclpy or message packages lives here. The samples each source holds
are in :mod:`pose_interp.store` (no ROS), the math in :mod:`pose_interp.core`. The node
(:mod:`pose_interp.ros.node`) assembles the parts; no part imports it.
"""
