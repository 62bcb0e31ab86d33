"""`hilmesh ctl --rig R events [--follow]`: a rig's events, recorded then live (like tail -f).

Zenoh keeps no history of events; the recorder does. So the last events come from the newest
recording of the rig (a file still being written is read up to its last flush), and `--follow`
then subscribes to `event/*` for what comes next.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import time
from pathlib import Path
from typing import Any

from hilmesh.cli.common import client_session, rig_from_args
from hilmesh.errors import HilmeshError
from hilmesh.mesh.codec import CodecError, decode_obj
from hilmesh.mesh.keys import Keys
from hilmesh.rig import Rig
from hilmesh.view.schemas import event_to_log


def newest_log(rig: Rig, where: str | None) -> Path | None:
    """The newest `<rig>-*.mcap` in `where` (a file is taken as it is) or the rig's out_dir."""
    if where is not None:
        p = Path(where)
        if p.is_file():
            return p
        if not p.is_dir():
            raise HilmeshError(f"--log {where}: no such file or directory")
        folder = p
    else:
        folder = Path(rig.out_dir)  # where `hilmesh record` writes by default (from the cwd)
    files = sorted(folder.glob(f"{rig.name}-*.mcap"), key=lambda f: f.stat().st_mtime)
    return files[-1] if files else None


def recorded_events(path: Path, rig: Rig) -> list[dict[str, Any]]:
    """Every event of a recording, in file order."""
    from hilmesh.record.columns import read_columns
    from hilmesh.record.reader import open_log

    prefix = f"hil/{rig.name}/event/"
    topics = [c.topic for c in open_log(path).channels().values() if c.topic.startswith(prefix)]
    if not topics:
        return []
    cols = read_columns(path, topics, payloads=topics)
    rows: list[tuple[int, dict[str, Any]]] = []
    for col in cols.values():
        for lt, payload in zip(col.log_time.tolist(), col.payloads or [], strict=False):
            try:
                rows.append((lt, decode_obj(payload)))
            except CodecError:
                continue
    rows.sort(key=lambda r: r[0])
    return [e for _lt, e in rows]


def event_line(event: dict[str, Any], as_json: bool) -> str:
    if as_json:
        return json.dumps(event, default=str)
    wall = event.get("wall")
    if isinstance(wall, int | float) and math.isfinite(wall):
        stamp = time.strftime("%H:%M:%S", time.localtime(wall)) + f".{int(wall * 1000) % 1000:03d}"
    else:
        stamp = "--:--:--.---"
    levels = {1: "debug", 2: "info", 3: "WARN", 4: "ERROR", 5: "FATAL"}
    log = event_to_log(event, 0)
    return (
        f"{stamp} {levels.get(log['level'], '?'):<5} {event.get('source', '?')}: {log['message']}"
    )


def run_events(args: argparse.Namespace) -> int:
    from hilmesh.mesh.session import stop_on_signals

    if args.lines < 0:
        raise HilmeshError(f"-n must be >= 0, got {args.lines}")
    if args.duration is not None and not args.duration > 0:
        raise HilmeshError(f"--for must be > 0, got {args.duration:g}")
    rig = rig_from_args(args)
    kinds = set(args.kind or ())
    seen: set[tuple[Any, ...]] = set()
    log = newest_log(rig, args.log)
    if log is None:
        note = f"no recording of rig {rig.name} in {args.log or rig.out_dir}"
        print(f"hilmesh ctl events: {note}" + ("; live events follow" if args.follow else ""))
    elif args.lines:
        events = [e for e in recorded_events(log, rig) if not kinds or e.get("kind") in kinds]
        if not args.json:
            print(f"(last {min(args.lines, len(events))} of {len(events)} events in {log})")
        for e in events[-args.lines :]:
            seen.add((e.get("source"), e.get("kind"), e.get("wall")))
            print(event_line(e, args.json))
    if not args.follow:
        return 0
    got: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    end = time.monotonic() + args.duration if args.duration else math.inf
    with stop_on_signals() as stop, client_session(rig) as session:
        sub = session.declare_subscriber(
            Keys(rig.name).events(), lambda s: got.put(s.payload.to_bytes())
        )
        try:
            while not stop.is_set() and time.monotonic() < end:
                try:
                    payload = got.get(timeout=min(0.1, max(0.0, end - time.monotonic())))
                except queue.Empty:
                    continue
                try:
                    e = decode_obj(payload)
                except CodecError as exc:
                    print(f"(unreadable event: {exc})", flush=True)
                    continue
                if (kinds and e.get("kind") not in kinds) or (
                    (e.get("source"), e.get("kind"), e.get("wall")) in seen
                ):
                    continue
                print(event_line(e, args.json), flush=True)
        finally:
            sub.undeclare()
    return 0
