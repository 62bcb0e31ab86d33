"""Line links: how a line-based driver's lines reach its instrument, below the drivers.

`transport`: a pyserial port or a PyVISA resource as a link (spacing, strict reply reading,
consecutive timeouts make the instrument frozen, a dead port is LinkDown); `scpi_line`: SCPI's
program and response messages; `scpi_profile`: one vendor's dialect as TOML data;
`scpi_session`: a profile's commands over a link (read-backs, the error queue). Links know no
Driver; what fails here is a DriverError (hilmesh.stations.errors).
"""
