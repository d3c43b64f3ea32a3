"""Drift (wind/current) field models, forecast file I/O, rosbag2 record/replay, forecast and map nodes."""
