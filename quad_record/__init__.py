"""Recordings: the rosbag2-compatible MCAP writer and reader, the recorder node, and the
analysis, figures and replay of a recorded flight."""
