"""CAN stations: a driver on python-can and cantools (`can+<interface>://<channel>?map=...`), the
TOML maps from component signals to DBC signals, frame protection, and simulated devices."""
