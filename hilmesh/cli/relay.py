"""`hilmesh relay`: a TCP relay that delays each direction, with jitter, loss, a bandwidth cap,
cuts and flapping, to try a rig (or two sites' routers) over a long, imperfect link.

SIGUSR1 cuts the link, SIGUSR2 restores it; each cut and each restore is one line on stdout with
its wall-clock time, so a test or an operator can line the outage up with the recordings.
"""

from __future__ import annotations

import argparse
import signal
import sys
from typing import Any

from hilmesh.errors import ConfigError
from hilmesh.mesh.session import stop_on_signals


def _address(text: str, what: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ConfigError(what, f"expected HOST:PORT, got {text!r}")
    return host.strip("[]"), int(port)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "relay",
        help="forward a TCP port with delay, jitter, loss, a bandwidth cap, cuts (a long link)",
        description="Forward connections from --listen to --to, holding every byte --delay-ms "
        "(+- --jitter-ms) in each direction, order kept, memory bounded. --loss delays a chunk "
        "that lost a segment by TCP's retransmission (nothing is dropped: the stream is TCP). "
        "SIGUSR1 cuts the link, SIGUSR2 restores it. Point clients at the relay instead of the "
        "router: tcp/ and tls/ both pass through unchanged.",
    )
    p.add_argument("--to", required=True, metavar="HOST:PORT", help="where to forward (router)")
    p.add_argument(
        "--listen", default="127.0.0.1:0", metavar="HOST:PORT", help="default a free loopback port"
    )
    p.add_argument("--delay-ms", type=float, required=True, metavar="MS", help="one-way delay")
    p.add_argument("--jitter-ms", type=float, default=0.0, metavar="MS", help="+- on the delay")
    p.add_argument("--loss", default="0", metavar="SHARE", help='segments lost: 0.01 or "1 %%"')
    p.add_argument(
        "--retransmit-ms",
        type=float,
        metavar="MS",
        help="a lost segment's resend (default 2 x delay + 200)",
    )
    p.add_argument("--bandwidth", metavar="RATE", help='a cap each way, e.g. "2 Mbit/s"')
    p.add_argument("--flap-every", metavar="TIME", help='cut the link every TIME, e.g. "1 s"')
    p.add_argument("--flap-down", metavar="TIME", help="each flap's cut (default: half of it)")
    p.add_argument("--flap-for", metavar="TIME", help="flap this long (default: until stopped)")
    p.add_argument(
        "--hold",
        action="store_true",
        help="a cut goes silent (connections kept, nothing passes) instead of dropping them",
    )
    p.add_argument("--seed", type=int, default=0, help="of the jitter and loss draws")
    p.set_defaults(func=run)


def faults_of(args: argparse.Namespace) -> Any:
    """The `LinkFaults` the arguments ask for; a bad one is a ConfigError naming its option."""
    from hilmesh.configfile.check import quantity, share
    from hilmesh.mesh.linkfaults import LinkFaults

    def time_of(value: str | None, what: str) -> float | None:
        return None if value is None else quantity(value, "s", what, "")

    rate = quantity(args.bandwidth, "bit/s", "--bandwidth", "") if args.bandwidth else None
    try:
        return LinkFaults(
            delay=args.delay_ms / 1000.0,
            jitter=args.jitter_ms / 1000.0,
            loss=share(args.loss, "--loss", ""),
            retransmit=None if args.retransmit_ms is None else args.retransmit_ms / 1000.0,
            bandwidth=None if rate is None else rate / 8.0,
            flap_every=time_of(args.flap_every, "--flap-every"),
            flap_down=time_of(args.flap_down, "--flap-down"),
            flap_for=time_of(args.flap_for, "--flap-for"),
            seed=args.seed,
        )
    except ValueError as exc:
        raise ConfigError("hilmesh relay", str(exc)) from None


def _said(outage: Any) -> None:
    if outage.end is None:
        print(f"hilmesh relay: link cut at {outage.start:.3f}", flush=True)
    else:
        print(
            f"hilmesh relay: link back at {outage.end:.3f} after "
            f"{outage.end - outage.start:.3f} s ({outage.dropped_bytes} bytes dropped)",
            flush=True,
        )


def run(args: argparse.Namespace) -> int:
    from hilmesh.mesh.relay import DelayRelay

    if not args.delay_ms >= 0:
        raise ConfigError("--delay-ms", f"must be >= 0, got {args.delay_ms}")
    faults = faults_of(args)
    target = _address(args.to, "--to")
    listen = _address(args.listen, "--listen")
    try:
        relay = DelayRelay(target, listen=listen, faults=faults, hold=args.hold)
    except OSError as exc:
        raise ConfigError("--listen", f"cannot listen on {args.listen}: {exc.strerror}") from None
    relay.on_change = _said
    host, port = relay.address
    with stop_on_signals() as stop, relay:
        signal.signal(signal.SIGUSR1, lambda *_: relay.cut(hold=args.hold))
        signal.signal(signal.SIGUSR2, lambda *_: relay.restore())
        extra = f" +- {args.jitter_ms:g}" if args.jitter_ms else ""
        print(
            f"hilmesh relay: listening on {host}:{port} -> {target[0]}:{target[1]}, "
            f"{args.delay_ms:g}{extra} ms each way",
            flush=True,
        )
        stop.wait()
    print(
        f"hilmesh relay: stopped ({relay.connections} connections, {relay.bytes_up} bytes up, "
        f"{relay.bytes_down} down, {len(relay.outages)} cuts, {relay.dropped_bytes} bytes "
        f"dropped, {relay.refused} refused, {relay.retransmits} retransmits)",
        file=sys.stderr,
        flush=True,
    )
    return 0
