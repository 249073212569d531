"""The agent: formulation, PPO (TorchRL), the PID baseline, the trainer/evaluate/pid nodes, the in-process env."""
