"""Simulated CAN devices: the mirror of the CAN driver behind the same map and DBC, served on a
python-can bus (`virtual`, `udp_multicast`, a real interface) or on the socketcand server here."""
