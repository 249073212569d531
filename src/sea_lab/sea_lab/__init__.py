"""Studies and comparisons: experiment, study, compare, tune-pid, identify."""
