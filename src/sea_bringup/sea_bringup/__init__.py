"""Bring-up of the stand and the training graph, and the ros2 verbs of wheel installs."""
