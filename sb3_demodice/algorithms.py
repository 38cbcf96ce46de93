"""The algorithms by their command-line names (``--algo``, zoo_configs/<name>.yml): the one registry."""

from __future__ import annotations

from sb3_demodice.bc import BC
from sb3_demodice.bcnd import BCND
from sb3_demodice.common.offline_algorithm import OfflineAlgorithm
from sb3_demodice.demodice import DemoDICE
from sb3_demodice.iswbc import ISWBC
from sb3_demodice.valuedice import ValueDICE

ALGORITHMS: dict[str, type[OfflineAlgorithm]] = {
    "demodice": DemoDICE,
    "valuedice": ValueDICE,
    "bcnd": BCND,
    "bc": BC,
    "iswbc": ISWBC,
}
