"""A run's report: one self-contained HTML page per recording (`hilmesh report RUN.mcap`).

The page carries everything in itself (inline CSS, figures as base64 PNG, no external URL), so
it can be attached to a CI job, mailed or archived beside its recording and still open anywhere.
"""
