"""Synthetic off-road sites rendered into ROS bags with exact ground truth (the ``simulate`` stage)."""
