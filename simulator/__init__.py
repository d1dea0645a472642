"""The forest simulator: Montmorency-style bags (Husky, HDL-32E, camera, IMU) with ground truth.

Public API: :func:`simulate_site` (bags of a site), :func:`simulate_trajectory` (one bag),
:func:`simulate_drive` (true motion only), :func:`load_site`, :func:`site_names`,
:func:`build_world`, ``TERRAIN_NAMES``; ``SteppedSimulation`` (the robot stepped one control
period at a time under an external command, with ``Step`` and ``RawMessage``); faults:
``Fault``, ``Window``, :func:`fault_list`
(the fault classes: ``forestdata.simulator.faults``). Imports are lazy so ``import forestdata``
stays light.
"""

from __future__ import annotations

__all__ = [
    "TERRAIN_NAMES",
    "Fault",
    "RawMessage",
    "SimSettings",
    "Step",
    "SteppedSimulation",
    "Window",
    "build_world",
    "fault_list",
    "load_site",
    "simulate_drive",
    "simulate_site",
    "simulate_trajectory",
    "site_names",
]


def __getattr__(name: str):
    if name in (
        "simulate_site",
        "simulate_trajectory",
        "simulate_drive",
        "SimSettings",
    ):
        from forestdata.simulator import simulate

        return getattr(simulate, name)
    if name in ("SteppedSimulation", "Step", "RawMessage"):
        from forestdata.simulator import stepper

        return getattr(stepper, name)
    if name in ("Fault", "Window", "fault_list"):
        from forestdata.simulator import faults

        return getattr(faults, name)
    if name in ("load_site", "site_names", "build_world"):
        from forestdata.simulator import world

        return getattr(world, name)
    if name == "TERRAIN_NAMES":
        from forestdata.simulator.terrain import TERRAIN_NAMES

        return TERRAIN_NAMES
    raise AttributeError(name)
