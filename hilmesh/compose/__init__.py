"""Composition: nodes of one rig wired together inside one process."""
