"""Recordings: reading MCAP, info, replay (online, into a fresh stack, under Foxglove's playback
bar), and the ROS 2 export."""
