"""Height filters: :mod:`fusion.filters.paper` (the published 2-state baseline) and
:mod:`fusion.filters.height` (the default 4-state filter). Each has a matrix form
(``*_matrices``) that the tests run through ``filterpy.kalman.KalmanFilter``."""
