"""Line links: how a line-based driver's lines reach its instrument, below the drivers.

`line`: LineLink, the query loop written once (spacing, flush, retry, consecutive timeouts make
the instrument frozen, late replies drained, garbage counted); `transport`: a pyserial port as
a LineLink (and the URL -> port helpers); `visa`: a PyVISA resource as one; `scpi_line`: SCPI's
program and response messages; `scpi_profile`: one vendor's dialect as TOML data;
`scpi_session`: a profile's commands over a link (read-backs, the error queue). Links know no
Driver; what fails here is a DriverError (hilmesh.stations.errors).
"""
