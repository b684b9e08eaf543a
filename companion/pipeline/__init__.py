"""From decoded messages to the estimator: the identity and clock authority, stream
selection, and the Pipeline that feeds :class:`fusion.estimator.Estimator`.

``authority`` answers who is the vehicle, who is the reference and what time it is on
the vehicle (``clock`` holds the two clock models it uses); ``select`` picks the one IMU,
barometer and attitude stream that feeds the filter; ``core`` is the Pipeline itself,
the same for replay, the live companion and the library API.
"""

from companion.pipeline.core import Pipeline

__all__ = ["Pipeline"]
