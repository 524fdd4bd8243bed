"""Evaluation of recorded runs (paper Section V): mean errors, OS/OF/SSE, figures, reports.

No ROS import: runs are read from their MCAP files with ``mcap`` and ``rosbags``.
Modules: metrics (numpy indices), schema (rosbag2 ros2msg schema text), bag (MCAP -> Run),
figures (matplotlib), report (tables, Table II, Markdown), cli (command line).
"""
