"""msg_tools: ROS message conversion and MCAP run-log I/O (DESIGN.md layer 2).

Nothing is implemented here yet: the converters, the rosbag2-compatible writer and the reader are
the work of the "ROS 2 simulator node, msg_tools and MCAP run logs" issue. The package exists so
that the packaging (setup.py, colcon) already has its final shape.
"""
