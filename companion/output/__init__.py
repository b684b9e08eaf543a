"""What leaves as a result: the output gate and per-autopilot encoding towards the
autopilot, and the track, CSV, plots and report of a replay."""
