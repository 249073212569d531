"""Command-line helpers shared by the project's tools (no rclpy)."""

from __future__ import annotations


def strip_ros_args(argv: list[str]) -> list[str]:
    """Drop `--ros-args ... [--]` (`ros2 run` may pass them to a tool that has no ROS parameters)."""
    out, skipping = [], False
    for arg in argv:
        if arg == "--ros-args":
            skipping = True
        elif skipping and arg == "--":
            skipping = False
        elif not skipping:
            out.append(arg)
    return out
