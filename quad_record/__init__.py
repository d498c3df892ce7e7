"""Recordings: the rosbag2-compatible MCAP writer and reader and the recorder node; the
analysis (decode -> monitors -> metrics -> report and plots -> the analyze CLI) and replay."""
