"""sb3-demodice: offline imitation from few expert and many imperfect demonstrations, on Stable-Baselines3."""

from sb3_demodice.algorithms import ALGORITHMS
from sb3_demodice.batched import BatchedRuns, train_members
from sb3_demodice.bc import BC
from sb3_demodice.bcnd import BCND
from sb3_demodice.common.offline_algorithm import NonFiniteError, OfflineAlgorithm
from sb3_demodice.data.loader import load_transitions
from sb3_demodice.data.transitions import DataError, Transitions
from sb3_demodice.demodice import DemoDICE
from sb3_demodice.iswbc import ISWBC
from sb3_demodice.valuedice import ValueDICE

__version__ = "0.1.0"

__all__ = [
    "ALGORITHMS",
    "BC",
    "BCND",
    "ISWBC",
    "BatchedRuns",
    "DataError",
    "DemoDICE",
    "NonFiniteError",
    "OfflineAlgorithm",
    "Transitions",
    "ValueDICE",
    "__version__",
    "load_transitions",
    "train_members",
]
