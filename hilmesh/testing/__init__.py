"""HIL tests in pytest: the `hil_rig` and `hil_scenario` fixtures (`hilmesh.testing.plugin`, a
`pytest11` entry point), a live rig to act on and wait on, and assertions on its recording."""
