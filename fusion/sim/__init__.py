"""Physical sensor simulator: trajectories with truth, sensor grades and error models, and
the scenarios (the paper's experiments, a multicopter flight) as :class:`Dataset` objects.

    from fusion.sim import SCENARIOS, ErrorSources
    ds = SCENARIOS["paper_exp2"](seed=1)
    ds = multicopter_flight(seed=3, duration_s=120, errors=ErrorSources().without("weather"))
"""

from fusion.sim.dataset import Dataset
from fusion.sim.scenarios import (
    SCENARIOS,
    multicopter_flight,
    paper_exp1,
    paper_exp2,
    static,
)
from fusion.sim.sensors import GRADES, MULTICOPTER, PAPER, SensorGrade
from fusion.sim.simulate import ErrorSources, Site, Weather, simulate

__all__ = [
    "GRADES",
    "MULTICOPTER",
    "PAPER",
    "SCENARIOS",
    "Dataset",
    "ErrorSources",
    "SensorGrade",
    "Site",
    "Weather",
    "multicopter_flight",
    "paper_exp1",
    "paper_exp2",
    "simulate",
    "static",
]
