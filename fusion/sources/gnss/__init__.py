"""GNSS altitude: an absolute height that bounds the barometer's drift."""
