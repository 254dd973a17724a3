"""A recording as a ROS 2 bag: the messages and the export."""
