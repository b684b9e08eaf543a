"""heightfuse.fusion — pure height estimation: no I/O, no clocks, no MAVLink.

Everything here takes plain samples in SI units (seconds on the vehicle's clock, metres,
pascals, m/s², rad) and returns plain estimates. Heights are up-positive; the one place
where the NED "down" axis meets our "up" is :mod:`fusion.frames`.
"""

from fusion.samples import Estimate, Health

__all__ = ["Estimate", "Health"]
