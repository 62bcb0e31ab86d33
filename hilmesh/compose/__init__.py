"""Composition: nodes built by name, and several nodes of one rig in one process.

`nodes` builds a node (`hilmesh.mesh.node`) by its name in the rig,
`process` runs several on one Zenoh session, `steplink` carries the sim host's step to its
bindings over the mesh or in the same process.
"""
