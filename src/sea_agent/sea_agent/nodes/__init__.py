"""The ROS nodes: the 100 Hz control loop and the trainer, evaluate and pid nodes on it."""
