"""What only stands in for hardware: instrument, Modbus and CAN device simulators.

A lab runs `hilmesh/stations/` against its instruments; these run where an instrument is not,
so the real drivers (pyserial, PyVISA, pymodbus, python-can and all) are exercised end to end:

- `instrument/`: SCPI supplies / loads and AK dynos on a pty or TCP port, a component Model
  or a plant behind them (`hilmesh instrument-sim`);
- `modbus`: the Modbus TCP sub-device of a fuel-cell bench (H2 valve, stack temperature),
  `python -m hilmesh.emulators.modbus`, as `hilmesh up` runs it for a rig's `modbus-sim`;
- `can/`: CAN devices behind a map (an inverter, a BMS) and the socketcand server that carries
  their bus across processes (`hilmesh instrument-sim --can`).

Emulators may import what both ends of a wire share from the driver side (SCPI profiles, CAN
maps, frames and checksums); no station code ever imports an emulator.
"""
