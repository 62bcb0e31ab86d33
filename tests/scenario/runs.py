"""Running `hilmesh test` as a user does, for the scenario process tests."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCEN = ROOT / "deploy" / "scenarios"


def hilmesh_test(*args: str, timeout: float = 150) -> subprocess.CompletedProcess[str]:
    """`python -m hilmesh test ARGS...` from the repository root, its output captured."""
    return subprocess.run(
        [sys.executable, "-m", "hilmesh", "test", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )
