"""PPO: networks, losses, the fused update, the learner process, buffers, policies, checkpoints."""
