"""Safety supervisor: the only publisher of /current_cmd, gating what the agent asks for."""
