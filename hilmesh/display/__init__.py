"""How the mesh's messages read in Foxglove: a JSON schema per key (schemas) and events as
`foxglove.Log` lines (eventlog). Shared by the live view, the recorder's export and the CLI, so a
recording and a running rig look the same."""
