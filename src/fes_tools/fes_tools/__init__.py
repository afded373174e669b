"""Shared ROS tooling of the FES suite: QoS and topic names, MCAP bag recorder and player, process launcher, run reports."""
