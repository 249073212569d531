"""Safety supervisor: the only publisher of /current_cmd; saturation, learning boundary, e-stop, current clamp, staleness, remote shutoff."""
