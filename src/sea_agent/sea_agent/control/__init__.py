"""Classical force controllers: PID, DOB + PID, and the named baselines with their gain files."""
