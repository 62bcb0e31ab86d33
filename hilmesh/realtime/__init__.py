"""Real time for a rig's processes: the `[realtime]` settings, what the OS grants of them, pacing
on an absolute clock, the step statistics (TET and lateness), the watchdog for a step thread
that stops yielding, and the machine's floor (`hilmesh rt check`)."""
