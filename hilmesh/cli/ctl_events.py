"""`hilmesh ctl RIG events [--follow]`: a rig's events, recorded then live (like tail -f).

Zenoh keeps no history of events; the recorder does. So the last events come from the newest
recording of the rig (a file still being written is read up to its last flush; with `--follow`,
once the recorder has flushed twice after the subscription began), and `--follow` subscribes to
`event/*` for what comes next. A recording names its rig and router in its metadata, so
`hilmesh ctl events FILE.mcap` needs no rig file.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import queue
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hilmesh.errors import HilmeshError

EPILOG = """\
examples:
  hilmesh ctl RIG events -n 50                      # the newest recording in the rig's out_dir
  hilmesh ctl RIG events --out /data/runs           # ... in another folder
  hilmesh ctl events hilmesh-out/battery-20250101-120000-000.mcap     # no rig file needed
  hilmesh ctl RIG events --follow --kind fault --kind transfer
"""


def add_events(ev: argparse.ArgumentParser) -> None:
    ev.description = (
        "Print the last events of a recording of the rig: the newest <rig>-*.mcap in --out DIR "
        "(default: the rig's [record] out_dir, from the current folder), or RECORDING. With "
        "--follow, keep printing live events until Ctrl-C. No recording found is an error "
        "(exit 1) naming where it looked."
    )
    ev.epilog = EPILOG
    ev.formatter_class = argparse.RawDescriptionHelpFormatter
    ev.add_argument(
        "recording", nargs="?", metavar="RECORDING", help="an MCAP file, or a folder of them"
    )
    ev.add_argument("-o", "--out", metavar="DIR", help="folder of the rig's recordings")
    ev.add_argument("--log", metavar="FILE|DIR", help=argparse.SUPPRESS)  # RECORDING, as before
    ev.add_argument("-f", "--follow", action="store_true", help="then print live events")
    ev.add_argument("-n", "--lines", type=int, default=20, metavar="N", help="recorded (20)")
    ev.add_argument("--kind", action="append", metavar="KIND", help="only events of KIND")
    ev.add_argument("--for", dest="duration", type=float, metavar="S", help="follow S s only")
    ev.add_argument("--json", action="store_true", help="one JSON object per line")


class NoRecording(HilmeshError):
    """No recording where one was looked for; the message names the place."""


def newest_log(folder: Path, rig: str | None) -> Path | None:
    """The newest `<rig>-*.mcap` in `folder` (any rig's when `rig` is None)."""
    files = sorted(folder.glob(f"{rig or '*'}-*.mcap"), key=lambda f: f.stat().st_mtime)
    return files[-1] if files else None


def find_recording(rig: str | None, source: str | None, out: str | None, default: str) -> Path:
    """The recording to read: `source` (a file, or a folder's newest), else the newest of `rig`
    in `out`, else in `default` (the rig's out_dir)."""
    where = Path(source or out or default)
    if where.is_file():
        return where
    how = "RECORDING" if source else "--out" if out else "the rig's [record] out_dir"
    whose = f"of rig {rig} " if rig else ""
    if not where.is_dir():
        raise NoRecording(f"no recording {whose}in {where.resolve()} ({how}: no such folder)")
    found = newest_log(where, rig)
    if found is None:
        raise NoRecording(
            f"no recording {whose}in {where.resolve()} ({how}; a recording is "
            f"{rig or '<rig>'}-*.mcap)"
        )
    return found


def recording_rig(path: Path) -> tuple[str | None, tuple[str, ...]]:
    """The rig name and router endpoints a recording's metadata names."""
    from hilmesh.record.reader import open_log

    meta = open_log(path).metadata_dict().get("hilmesh.rig", {})
    try:
        connect = tuple(str(c) for c in json.loads(meta.get("connect", "[]")))
    except (ValueError, TypeError):
        connect = ()
    return meta.get("name") or None, connect


def recorded_events(path: Path) -> list[dict[str, Any]]:
    """Every event of a recording (`hil/<rig>/event/*`), in log-time order."""
    from hilmesh.mesh.codec import CodecError, decode_obj
    from hilmesh.record.columns import read_columns
    from hilmesh.record.reader import open_log

    topics = [
        c.topic
        for c in open_log(path).channels().values()
        if c.topic.count("/") == 3 and c.topic.split("/")[2] == "event"
    ]
    if not topics:
        return []
    cols = read_columns(path, topics, payloads=topics)
    rows: list[tuple[int, dict[str, Any]]] = []
    for col in cols.values():
        for lt, payload in zip(col.log_time.tolist(), col.payloads or [], strict=False):
            try:
                event = decode_obj(payload)
            except CodecError:
                continue
            if isinstance(event, dict):
                rows.append((lt, event))
    rows.sort(key=lambda r: r[0])
    return [e for _lt, e in rows]


def event_line(event: dict[str, Any], as_json: bool) -> str:
    from hilmesh.display.eventlog import event_to_log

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
    from hilmesh.cli.common import connect_of, peek_rig, rig_path

    if args.lines < 0:
        raise HilmeshError(f"-n must be >= 0, got {args.lines}")
    if args.duration is not None and not args.duration > 0:
        raise HilmeshError(f"--for must be > 0, got {args.duration:g}")
    source = args.recording or args.log
    path = rig_path(args, required=source is None)
    rig = peek_rig(path, connect_of(args)) if path is not None else None
    kinds = set(args.kind or ())
    seen: set[tuple[Any, ...]] = set()
    name, connect = (rig.name, rig.connect) if rig is not None else (None, ())
    try:
        log: Path | None = find_recording(name, source, args.out, rig.out_dir if rig else ".")
    except NoRecording as exc:
        if not args.follow:
            print(f"hilmesh ctl: error: {exc}", file=sys.stderr)
            return 1
        print(f"hilmesh ctl: {exc}; live events follow", file=sys.stderr, flush=True)
        log = None
    if log is not None and rig is None:
        name, connect = recording_rig(log)
        connect = connect_of(args) or connect
    if args.follow and (name is None or not connect):
        raise HilmeshError(f"{log} names no rig or router to follow: give RIG or --connect")
    with contextlib.ExitStack() as stack:
        # Live events are heard from before the recording is read: an event put meanwhile is
        # in one or the other (both: printed once), never in neither.
        live = stack.enter_context(_listening(name, connect)) if args.follow else None
        if live is not None and log is not None and args.lines:
            _await_flushes(log)
        if log is not None and args.lines:
            events = [e for e in recorded_events(log) if not kinds or e.get("kind") in kinds]
            if not args.json:
                print(f"(last {min(args.lines, len(events))} of {len(events)} events in {log})")
            for e in events[-args.lines :]:
                seen.add((e.get("source"), e.get("kind"), e.get("wall")))
                print(event_line(e, args.json))
        if live is not None:
            _follow(live, kinds, seen, args)
    return 0


def _await_flushes(log: Path, count: int = 2) -> None:
    """Wait until a recording still being written has grown `count` times (its recorder's
    periodic flushes), at most `count` flush periods and a second: an event put just before the
    live subscription began is in neither the file's last flush nor the subscription, until the
    recorder's next flush writes it. A finished file is read at once."""
    from hilmesh.record.mcapfile import FILE_METADATA
    from hilmesh.record.reader import open_log

    handle = open_log(log)
    if handle.summary is not None:
        return
    try:
        flush_s = float(handle.metadata_dict().get(FILE_METADATA, {}).get("flush_s", "0.5"))
    except ValueError:
        flush_s = 0.5
    flush_s = min(max(flush_s, 0.05), 5.0)
    deadline = time.monotonic() + count * flush_s + 1.0
    size = log.stat().st_size
    while count > 0 and time.monotonic() < deadline:
        time.sleep(min(0.05, flush_s / 4))
        grown = log.stat().st_size
        if grown != size:
            size, count = grown, count - 1


@contextlib.contextmanager
def _listening(rig: Any, connect: tuple[str, ...]) -> Iterator[queue.SimpleQueue[bytes]]:
    """The rig's live events, onto a queue, for as long as the block runs."""
    from hilmesh.cli.common import operator_session
    from hilmesh.mesh.keys import Keys

    got: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    with operator_session(connect) as session:
        sub = session.declare_subscriber(
            Keys(rig).events(), lambda s: got.put(s.payload.to_bytes())
        )
        try:
            yield got
        finally:
            sub.undeclare()


def _follow(
    got: queue.SimpleQueue[bytes], kinds: set[str], seen: set[tuple[Any, ...]], args: Any
) -> None:
    from hilmesh.mesh.codec import CodecError, decode_obj
    from hilmesh.mesh.session import stop_on_signals

    end = time.monotonic() + args.duration if args.duration else math.inf
    with stop_on_signals() as stop:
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
