"""When a measurement answers a step: the freshness rules of the CAN driver (pure functions).

`wait=latest`: the newest value of every signal, each younger than its message's timeout.
`wait=next`: besides, every value arrived after the step's setpoints reached the device: for a
command message the device echoes (its status carries the alive counter of the last command frame
it took), after the first frame that echoes a counter of this step's frames; for one it does
not, after this step's first frame of it went out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from hilmesh.stations.drivers.can.bus import Inbox, Outbox
from hilmesh.stations.drivers.can.mapping import CanMap, MessageMap


def since(canmap: CanMap, inbox: Inbox, outbox: Outbox, generation: int) -> float:
    """The time after which a frame reflects setpoints of `generation` (inf: not yet known,
    -inf: no condition). Call under the inbox's lock."""
    if not generation:
        return -math.inf
    after = -math.inf
    for name, mapped in canmap.commands.items():
        gen, sent_at, counter = outbox.sent.get(name, (0, 0.0, 0))
        if gen < generation:
            return math.inf  # not on the bus yet
        echoes = [m for m in canmap.measurements.values() if m.echo and m.echo[1] == name]
        if not echoes:
            after = max(after, sent_at)
            continue
        bits = mapped.protection.counter_bits
        for echo in echoes:
            assert echo.echo is not None
            got = inbox.decoded.get(echo.name, {}).get(echo.echo[0])
            if got is None or not taken(int(got), counter, bits):
                return math.inf  # the device has not taken it yet
            after = max(after, inbox.arrived[echo.name])
    return after


def taken(echo: int, sent: int, bits: int) -> bool:
    """An echoed counter at or past the counter sent (within half the counter's range)."""
    return (echo - sent) % (1 << bits) < 1 << (bits - 1)


def stale(
    signals: Mapping[str, MessageMap],
    values: Mapping[str, tuple[float, float]],
    after: float,
    now: float,
    timeout: float | None,
) -> list[tuple[str, MessageMap]]:
    """The signals whose newest value is missing, older than `after` or past its timeout."""
    return [
        (name, m)
        for name, m in signals.items()
        if name not in values
        or values[name][1] < after
        or now - values[name][1] > (timeout or m.timeout)
    ]
