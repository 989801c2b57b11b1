"""Compiled parts of the ROS adapter: the TFMessage reader (tfmessage.c, see ros/cdr.py)."""
