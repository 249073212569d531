"""TorchRL PPO agent that learns SEA force tracking through the graph; evaluation, PID baseline and analysis."""
