"""The in-process simulated stand: the batched TorchRL env, episodes, stacked runs, evaluation scenarios."""
