"""CAN stations: a driver on python-can and cantools (`can+<interface>://<channel>?map=...`), the
TOML maps from component signals to DBC signals and frame protection (the simulated devices that
speak the same maps are in hilmesh.emulators.can)."""
