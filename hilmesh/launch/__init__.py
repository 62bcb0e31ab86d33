"""Launching a rig on one machine: child processes that always stop, and `hilmesh up`.

`children` starts and stops daemons, `up` brings a rig (or one site of it) up and down in
order, `lines` and `summary` say what it does while it runs and at its end, `state` records
where its router is, `site_router` is a site's own router.
"""
