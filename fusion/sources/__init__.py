"""Measurement sources, one package each (after PX4 ekf2's ``aid_sources/``): ``control``
decides when to fuse (validity, time-outs, resets, fallbacks), ``fusion`` holds the
measurement model and the update math."""
