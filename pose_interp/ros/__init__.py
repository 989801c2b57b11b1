"""
The ROS adapter of pose_interp: message conversions, QoS profiles, parameters, source state.

Everything ROS-specific lives here and in ``pose_interp.node``; the math stays in
``pose_interp.core``.
"""
