"""Driver for the SEA Low-Level Controller: speaks its UDP protocol, publishes the 100 Hz sensor topics."""
