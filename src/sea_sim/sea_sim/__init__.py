"""Simulated SEA + pendulum plant behind a simulated Low-Level Controller (UDP), the hardware stand-in."""
