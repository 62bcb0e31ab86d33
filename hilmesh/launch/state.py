"""The running rig's state file: where `hilmesh up`'s router is and what its simulators opened.

`hilmesh up` writes it when every node is ready and removes it at the end; `hilmesh up RIG --only
NODE` reads it to bring one node back into the rig that is still running.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from hilmesh.rig import Rig


def state_path(out_dir: Path, rig: Rig) -> Path:
    return out_dir / "logs" / f"{rig.name}.up.json"


def write_state(out_dir: Path, rig: Rig, endpoint: str, drivers: dict[str, str]) -> Path:
    """Where the rig's router is and what its simulators opened, for a later `up --only`."""
    path = state_path(out_dir, rig)
    state = {"pid": os.getpid(), "endpoint": endpoint, "drivers": drivers}
    path.write_text(json.dumps(state), "utf-8")
    return path


def read_state(out_dir: Path, rig: Rig) -> dict[str, Any] | None:
    """The running rig's state, if the `up` that wrote it is still alive."""
    try:
        state = json.loads(state_path(out_dir, rig).read_text("utf-8"))
        os.kill(int(state["pid"]), 0)
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return state if isinstance(state, dict) else None
