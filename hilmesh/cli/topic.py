"""`hilmesh topic list|echo|hz RIG ...` (or `--rig FILE`): look at a running rig's keys from a
terminal."""

from __future__ import annotations

import argparse
import itertools
import json
import math
import queue
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

EPILOG_LIST = """\
examples:
  hilmesh topic list deploy/rigs/battery.toml            # live: rates, who is up
  hilmesh topic list deploy/rigs/battery.toml --static   # the rig's keys, no network
"""
EPILOG_ECHO = """\
examples:
  hilmesh topic echo deploy/rigs/battery.toml sim/battery/out -n 5
  hilmesh topic echo deploy/rigs/battery.toml 'event/*'
  hilmesh topic echo deploy/rigs/battery.toml station/cycler/info     # a queryable: asked once
"""
EPILOG_HZ = """\
example:
  hilmesh topic hz deploy/rigs/battery.toml station/cycler/meas --for 10
"""


def _rig_arg(p: argparse.ArgumentParser) -> None:
    from hilmesh.cli.common import add_rig_options

    add_rig_options(p, positional=True)


def register(subparsers: argparse._SubParsersAction) -> None:
    raw = argparse.RawDescriptionHelpFormatter
    p = subparsers.add_parser(
        "topic",
        help="list, echo or time the keys of a running rig",
        description="Look at a rig's keys from a terminal, in the style of `ros2 topic`.",
        epilog=EPILOG_LIST + EPILOG_ECHO + EPILOG_HZ,
        formatter_class=raw,
    )
    sub = p.add_subparsers(dest="topic_command", metavar="ACTION", required=True)
    ls = sub.add_parser(
        "list", help="the rig's keys, live rates", epilog=EPILOG_LIST, formatter_class=raw
    )
    _rig_arg(ls)
    ls.add_argument("--static", action="store_true", help="from the rig file only, no network")
    ls.add_argument("--wait", type=float, default=1.0, metavar="S", help="listen S s (1)")
    ls.add_argument("--json", action="store_true", help="print JSON")
    ls.set_defaults(func=run_list)
    echo = sub.add_parser(
        "echo", help="print each message of a key", epilog=EPILOG_ECHO, formatter_class=raw
    )
    _rig_arg(echo)
    echo.add_argument("key", metavar="KEY", help="sim/battery/out, hil/<rig>/..., or with *")
    echo.add_argument("-n", "--count", type=int, metavar="N", help="stop after N messages")
    echo.add_argument("--for", dest="duration", type=float, metavar="S", help="stop after S s")
    echo.add_argument("--json", action="store_true", help="one JSON object per line")
    echo.set_defaults(func=run_echo)
    hz = sub.add_parser("hz", help="message rate of a key", epilog=EPILOG_HZ, formatter_class=raw)
    _rig_arg(hz)
    hz.add_argument("key", metavar="KEY")
    hz.add_argument("--window", type=int, default=1000, metavar="N", help="samples (1000)")
    hz.add_argument("--every", type=float, default=1.0, metavar="S", help="print every S s")
    hz.add_argument("--for", dest="duration", type=float, metavar="S", help="stop after S s")
    hz.set_defaults(func=run_hz)


def _rig(args: argparse.Namespace) -> Any:
    from hilmesh.cli.common import connect_of, rig_path
    from hilmesh.rig import load_rig

    return load_rig(rig_path(args) or "", connect=connect_of(args))


def _positive(value: float | int | None, option: str) -> None:
    from hilmesh.errors import ConfigError

    if value is not None and not value > 0:
        raise ConfigError(option, f"must be > 0, got {value}")


# -- list ------------------------------------------------------------------------------------------
def run_list(args: argparse.Namespace) -> int:
    from hilmesh.view.ask import elsewhere
    from hilmesh.view.catalog import rig_keys

    _positive(args.wait, "--wait")
    rig = _rig(args)
    prefix = f"hil/{rig.name}/"
    heard = _Heard() if args.static else _listen(rig, prefix, args.wait)
    rows = _list_rows(rig_keys(rig), heard, prefix, live=not args.static)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    if not args.static and not any(k.startswith(f"{prefix}alive/") for k in heard.alive):
        print(f"note: {elsewhere(rig.name, heard.seen)}", file=sys.stderr)
    _print_list(rig.name, prefix, rows, live=not args.static)
    return 0


@dataclass
class _Heard:
    """What listening to a rig for a while found: samples per key, who is alive, other rigs."""

    counts: dict[str, int] = field(default_factory=dict)
    alive: set[str] = field(default_factory=set)
    seen: dict[str, list[str]] = field(default_factory=dict)
    waited: float = 0.0


def _listen(rig: Any, prefix: str, wait: float) -> _Heard:
    from hilmesh.cli.common import client_session
    from hilmesh.view.ask import rigs_seen

    heard = _Heard()
    with client_session(rig) as session:
        counts: dict[str, int] = {}

        def on_sample(sample: Any) -> None:
            key = str(sample.key_expr)
            counts[key] = counts.get(key, 0) + 1

        sub = session.declare_subscriber(f"{prefix}**", on_sample)
        for reply in session.liveliness().get(f"{prefix}alive/*", timeout=wait):
            if reply.ok is not None:
                heard.alive.add(str(reply.ok.key_expr))
        t0 = time.monotonic()
        time.sleep(max(0.0, wait - (time.monotonic() - t0)))
        heard.waited = wait
        sub.undeclare()
        heard.counts = dict(counts)
        heard.seen = rigs_seen(session, timeout=wait)
    return heard


def _list_rows(entries: Any, heard: _Heard, prefix: str, live: bool) -> list[dict[str, Any]]:
    """A row per key of the rig file (with its rate or owner's state when `live`), then the
    keys heard that the rig file does not name."""
    counts, waited = heard.counts, heard.waited
    rows = []
    known = {e.key for e in entries}
    for e in entries:
        row: dict[str, Any] = {
            "key": e.key,
            "kind": e.kind,
            "who": e.who,
            "what": e.what,
            "signals": e.signal_text(),
        }
        if live:
            if e.kind == "publication":
                n = counts.get(e.key, 0)
                row["rate_hz"] = round(n / waited, 1) if waited else None
                row["live"] = f"{n / waited:.1f} Hz" if n else "silent"
            elif e.kind == "liveliness":
                row["live"] = "up" if e.key in heard.alive else "down"
            else:
                owner = f"{prefix}alive/{e.who}"
                row["live"] = "owner up" if owner in heard.alive else "owner down"
        rows.append(row)
    for key in sorted(set(counts) - known):
        n = counts[key]
        rows.append(
            {
                "key": key,
                "kind": "publication",
                "who": "?",
                "what": "not in the rig file",
                "signals": "",
                "rate_hz": round(n / waited, 1),
                "live": f"{n / waited:.1f} Hz",
            }
        )
    return rows


def _print_list(name: str, prefix: str, rows: list[dict[str, Any]], live: bool) -> None:
    cols = ["key", "kind", "who"] + (["live"] if live else []) + ["carries"]
    for r in rows:
        r["carries"] = r["signals"] or r["what"]
    table = [
        [r["key"].removeprefix(prefix) if c == "key" else str(r[c]) for c in cols] for r in rows
    ]
    widths = [max(len(c), *(len(t[i]) for t in table)) for i, c in enumerate(cols)]
    print(f"rig {name} (keys under {prefix})")
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True)).rstrip())
    for t in table:
        print("  ".join(v.ljust(w) for v, w in zip(t, widths, strict=True)).rstrip())


# -- echo ------------------------------------------------------------------------------------------
def format_message(key: str, payload: bytes, units: dict[str, str], as_json: bool) -> str:
    """One line for a sample: a step message with units, an event, or the bytes it was."""
    from hilmesh.mesh.codec import CodecError, decode, decode_obj

    try:
        msg = decode(payload)
    except CodecError:
        msg = None
    if msg is not None:
        if as_json:
            body = {"key": key, "k": msg.k, "t": msg.t, "s": msg.signals, "src": msg.source}
            return json.dumps(body)
        values = "  ".join(
            f"{n} {_num(v)}{_unit(units.get(n, ''))}" for n, v in msg.signals.items()
        )
        src = f"  src {msg.source}" if msg.source else ""
        return f"k {msg.k}  t {msg.t:.6g} s  {values}{src}"
    try:
        obj = decode_obj(payload)
    except CodecError as exc:
        if as_json:
            return json.dumps({"key": key, "unreadable": str(exc), "bytes": len(payload)})
        return f"(unreadable: {exc}; {len(payload)} bytes)"
    if as_json:
        return json.dumps({"key": key, **obj}, default=str)
    if "kind" in obj and "source" in obj:
        from hilmesh.display.eventlog import event_to_log

        wall = obj.get("wall")
        stamp = time.strftime("%H:%M:%S", time.localtime(wall)) if isinstance(wall, float) else ""
        line = event_to_log(obj, 0)["message"]
        return f"{stamp} {obj['source']}: {line}".strip()
    return json.dumps(obj, default=str)


def _num(v: float) -> str:
    return f"{v:.6g}" if math.isfinite(v) else str(v)


def _unit(unit: str) -> str:
    return "" if unit in ("", "1") else f" {unit}"


def run_echo(args: argparse.Namespace) -> int:
    from hilmesh.cli.common import client_session
    from hilmesh.mesh.session import stop_on_signals
    from hilmesh.view.catalog import resolve, rig_keys

    _positive(args.count, "--count")
    _positive(args.duration, "--for")
    rig = _rig(args)
    key = resolve(rig, args.key)
    entries = {e.key: e for e in rig_keys(rig)}
    units = {k: dict(e.signals) for k, e in entries.items()}
    prefix = f"hil/{rig.name}/"
    entry = entries.get(key)
    with stop_on_signals() as stop, client_session(rig) as session:
        if entry is not None and entry.kind == "queryable":
            return _echo_query(session, key, args.json)
        samples: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
        sub = session.declare_subscriber(
            key, lambda s: samples.put((str(s.key_expr), s.payload.to_bytes()))
        )
        wild = "*" in key
        n = 0
        end = time.monotonic() + args.duration if args.duration else math.inf
        try:
            while not stop.is_set() and time.monotonic() < end:
                try:
                    got, payload = samples.get(timeout=min(0.1, max(0.0, end - time.monotonic())))
                except queue.Empty:
                    continue
                line = format_message(got, payload, units.get(got, {}), args.json)
                if wild and not args.json:
                    line = f"{got.removeprefix(prefix)}: {line}"
                print(line, flush=True)
                n += 1
                if args.count and n >= args.count:
                    break
        finally:
            sub.undeclare()
    return 0


def _echo_query(session: Any, key: str, as_json: bool) -> int:
    from hilmesh.view.ask import NoAnswer, ask

    req = {"op": "status"} if key.endswith("/ctl") else {}
    try:
        reply = ask(session, key, req, timeout=3.0)
    except NoAnswer as exc:
        print(f"hilmesh topic echo: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(reply, indent=None if as_json else 2, default=str))
    return 0


# -- hz --------------------------------------------------------------------------------------------
class Rate:
    """Arrival statistics of one key over a window of samples (ros2 topic hz style)."""

    def __init__(self, window: int) -> None:
        self.times: deque[float] = deque(maxlen=window + 1)
        self.count = 0
        self.last_k: int | None = None
        self.missing = 0

    def add(self, now: float, k: int | None) -> None:
        self.times.append(now)
        self.count += 1
        if k is not None:
            if self.last_k is not None and k > self.last_k + 1:
                self.missing += k - self.last_k - 1
            self.last_k = k if self.last_k is None else max(k, self.last_k)

    def line(self) -> str | None:
        if len(self.times) < 2:
            return None
        ts = list(self.times)
        gaps = [b - a for a, b in itertools.pairwise(ts)]
        mean = sum(gaps) / len(gaps)
        std = math.sqrt(sum((g - mean) ** 2 for g in gaps) / len(gaps))
        rate = 1.0 / mean if mean > 0 else math.inf
        k = "" if self.last_k is None else f"; k {self.last_k}, {self.missing} missing"
        return (
            f"average rate {rate:.2f} Hz  (min {min(gaps) * 1e3:.2f} ms, max "
            f"{max(gaps) * 1e3:.2f} ms, std {std * 1e3:.2f} ms, window {len(gaps)}){k}"
        )


def run_hz(args: argparse.Namespace) -> int:
    from hilmesh.cli.common import client_session
    from hilmesh.mesh.codec import CodecError, decode
    from hilmesh.mesh.session import stop_on_signals
    from hilmesh.view.catalog import resolve

    _positive(args.window, "--window")
    _positive(args.every, "--every")
    _positive(args.duration, "--for")
    rig = _rig(args)
    key = resolve(rig, args.key)
    prefix = f"hil/{rig.name}/"
    samples: queue.SimpleQueue[tuple[str, float, bytes]] = queue.SimpleQueue()
    rates: dict[str, Rate] = {}
    with stop_on_signals() as stop, client_session(rig) as session:
        sub = session.declare_subscriber(
            key, lambda s: samples.put((str(s.key_expr), time.monotonic(), s.payload.to_bytes()))
        )
        start = time.monotonic()
        end = start + args.duration if args.duration else math.inf
        next_print = start + args.every
        try:
            while not stop.is_set():
                now = time.monotonic()
                if now >= next_print or now >= end:
                    next_print += args.every
                    if not rates:
                        print(f"no message on {key} yet", flush=True)
                    for got, r in sorted(rates.items()):
                        text = r.line()
                        if text is not None:
                            name = got.removeprefix(prefix)
                            print(f"{name}: {text}" if len(rates) > 1 or "*" in key else text)
                    sys.stdout.flush()
                    if now >= end:
                        break
                try:
                    got, t, payload = samples.get(timeout=max(0.0, min(next_print, end) - now))
                except queue.Empty:
                    continue
                try:
                    k: int | None = decode(payload).k
                except CodecError:
                    k = None
                rates.setdefault(got, Rate(args.window)).add(t, k)
        finally:
            sub.undeclare()
    return 0
