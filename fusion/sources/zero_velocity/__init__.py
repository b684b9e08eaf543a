"""Zero-velocity updates: the vehicle at rest (still, or disarmed on the ground)."""
