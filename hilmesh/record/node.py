"""The recorder node: every key of a rig into an MCAP log (hilmesh.record.recorder does the work).

Composed beside the sim host it never blocks the step path: subscriber callbacks only stamp and
queue into the log's bounded queue, one writer thread owns the file, and what the queue refuses
is counted and reported in the summary and on `event/recorder`, never dropped silently.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import zenoh

from hilmesh.mesh import presence
from hilmesh.mesh.keys import Keys
from hilmesh.mesh.node import Node
from hilmesh.record.common import RecorderStats
from hilmesh.rig import Rig

NAME = "recorder"


class RecorderNode(Node):
    """Records `hil/<rig>/**` until stopped; the file is finished at close."""

    kind = NAME

    def __init__(
        self,
        rig: Rig,
        out_dir: str | Path | None = None,
        flush_s: float = 0.5,
        rotate_bytes: int | None = None,
        rotate_s: float | None = None,
        info_timeout: float = 2.0,
        site: str | None = None,
    ) -> None:
        from hilmesh.rig.sites import node_name

        super().__init__(node_name(NAME, site))  # one recorder per site: recorder-<site>
        self.site = site
        self.rig = rig
        self.out_dir = Path(out_dir) if out_dir is not None else Path(rig.out_dir)
        self.flush_s = flush_s
        self.rotate_bytes = rotate_bytes
        self.rotate_s = rotate_s
        self.info_timeout = info_timeout
        self.stats: RecorderStats | None = None
        self.warning: str | None = None
        self._recorder: Any = None
        self._log: Any = None
        self._ready = threading.Event()

    def on_activate(self, session: zenoh.Session) -> None:
        from hilmesh.record.recorder import Recorder, make_log

        presence.claim(session, Keys(self.rig.name), self.name, "a recorder")

        def announce(path: Path) -> None:
            if self._ready.is_set():  # the first file is announced in the ready line
                self.log(f"hilmesh record: writing {path}")

        self._log = make_log(
            self.rig,
            self.out_dir,
            self.flush_s,
            self.rotate_bytes,
            self.rotate_s,
            on_file=announce,
            site=self.site,
        )
        self._recorder = Recorder(
            self.rig, session, self._log, info_timeout=self.info_timeout, name=self.name
        )
        self._log.start()
        if not self._recorder.start():
            self.warning = "own event did not come back through the router within 2 s"
        self._ready.set()

    def ready_line(self) -> str:
        path = self._log.path if self._log is not None else None
        note = f" (warning: {self.warning}; recording anyway)" if self.warning else ""
        return f"hilmesh record: ready, writing {path}{note}"

    def run(self, stop: threading.Event) -> None:
        self._recorder.run(stop)

    def on_close(self) -> list[str]:
        if self._recorder is None:
            return []
        self.stats = self._recorder.close()
        self._recorder = None
        return [self.stats.error] if self.stats.error else []

    def summary(self) -> dict[str, Any]:
        s = self.stats
        if s is None:
            return {}
        return {
            "received": s.received,
            "written": s.written,
            "dropped": s.dropped,
            "files": list(s.files),
        }
