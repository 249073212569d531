"""The learning problem: reward, F_d(t) trajectories, the formulation (no torch)."""
