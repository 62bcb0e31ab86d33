"""Live view of a running rig for Foxglove: one channel per key, events, status and services.

The bridge is a subscriber like any other: it decimates what it shows and drops display frames
rather than slowing anything on the step path. The JSON messages and schemas are the same as
those of `hilmesh log export --format foxglove`, so one Foxglove layout serves a live rig and
its recordings.
"""
