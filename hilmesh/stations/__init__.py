"""What runs in a lab: a station daemon owning one instrument through a Driver.

Three layers, imports pointing down only:

- `daemon/`: the station process: plan (the rig resolved, no I/O), core (state machine,
  limits, the step path), node (the mesh), and the command stream and envelope it checks;
- `drivers/`: the `Driver` contract and its backends chosen by URL (sim, scpi, ak, fuelcell,
  can): setpoints and measurements in SI by signal name, an instrument's protocol underneath;
- `links/`: how lines reach an instrument: pyserial and VISA links with their query loop, SCPI's
  line grammar, a vendor's dialect as a TOML profile and the session of its commands.

`errors` holds the DriverError every layer raises. What only stands in for an instrument
(simulators of instruments, Modbus and CAN devices) is hilmesh.emulators, never imported here.
"""
