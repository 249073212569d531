"""The `ros2` verbs of this project for installs without ros2cli (see docs/cli.md)."""
