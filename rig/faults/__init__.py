"""Faults: what goes wrong on the bus, in the devices, in the IMU and on the floor.

`parse_fault` reads the command line's fault texts, `Fault` is a scenario's `[[fault]]`
table, `FaultInjector` applies them to a run; `rig.tools.fault_matrix` runs every controller
against a set of them (`sets/`). The map:

- `base`: what every fault is (window, registry of kinds, hooks, its state in a run);
- one module per place the kinds act: `frames` (drop, delay, duplicate, reorder, bitflip,
  corrupt, dlc, freeze), `bus` (babble, bus_off, interface_down, and the bus time),
  `devices` (watchdog, estop, current_limit, encoder_stuck, encoder_noise, under_voltage,
  silent), `imu` (imu_bias, imu_drift, imu_noise, imu_stuck, imu_dropout), `plant` (ice,
  push, payload, slope);
- `parse`: the table and command line forms; `injector`: the master's hooks.
"""

from rig.errors import FaultError

# The kinds register as their modules are imported, so this order is the order of KINDS
# (the kinds listed in error messages and the scenario's Fault union), as in docs/faults.md.
from rig.faults import frames, bus, devices, imu, plant  # noqa: F401  # isort: skip
from rig.faults.injector import FaultInjector
from rig.faults.parse import Fault, format_fault, parse_fault, validate_fault

__all__ = ["Fault", "FaultError", "FaultInjector", "format_fault", "parse_fault", "validate_fault"]
