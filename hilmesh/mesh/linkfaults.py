"""What a lossy, jittery, narrow WAN does to a TCP byte stream: the relay's fault model, pure.

The relay carries TCP, and a Zenoh link between sites is TCP (or TLS over TCP). TCP never hands
the application a lost, duplicated or reordered byte: it retransmits and puts segments back in
order. So, honestly modelled for a TCP-carried Zenoh link:

- **delay and jitter**: each chunk (what one read returned) waits `delay` +- `jitter`
  (uniform), but never overtakes the chunk before it: the receiver's TCP releases in order, so a
  late chunk holds everything behind it (head-of-line blocking), and the jitter the application
  sees is one-sided (later, never earlier than the chunk before).
- **loss**: a share of *segments* (`loss`, per 1460-byte segment, so a big chunk is likelier to
  lose one) is lost on the wire; TCP resends it one retransmission time later (`retransmit`,
  by default the round trip plus 200 ms, Linux's least RTO), and the chunk, with everything
  behind it, is held that much longer. Nothing is dropped: Zenoh sees a late burst, as it
  would over a lossy WAN. Cutting the connection instead would model a reset, not loss; that
  is the relay's `cut`.
- **reordering** is not meaningful above TCP (the receiver undoes it; what is left is the wait
  of the bytes behind a late segment, which is the jitter above): the relay never reorders.
- **bandwidth**: chunks leave at most at `bandwidth` bytes/s, each after the previous one has
  been serialised (a bottleneck link); the relay's bounded buffer then fills and TCP's flow
  control pushes back on the sender, as a narrow link's queue does.
- **flap**: every `flap_every` s the link goes down for `flap_down` s, for `flap_for` s in all.

Every random draw comes from a `random.Random` seeded by (`seed`, connection, direction): a
run with the same seed and the same chunks gives the same schedule.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

SEGMENT = 1460
"""Bytes of one TCP segment on an Ethernet path (1500 MTU less IP and TCP headers)."""
MIN_RTO = 0.2
"""Linux's least retransmission timeout (s)."""


@dataclass(frozen=True)
class LinkFaults:
    """A link's faults (SI: seconds, bytes/s, shares); the defaults are a clean link."""

    delay: float = 0.0
    jitter: float = 0.0
    loss: float = 0.0
    retransmit: float | None = None  # None: 2 x delay + MIN_RTO
    bandwidth: float | None = None  # bytes/s; None: no cap
    flap_every: float | None = None  # s between the starts of two cuts
    flap_down: float | None = None  # s each cut lasts; None: half of flap_every
    flap_for: float | None = None  # s of flapping from the start; None: until closed
    seed: int = 0

    def __post_init__(self) -> None:
        def check(ok: bool, what: str) -> None:
            if not ok:
                raise ValueError(what)

        check(self.delay >= 0, f"delay must be >= 0 s, got {self.delay}")
        check(0 <= self.jitter <= self.delay, f"jitter must be in [0, delay], got {self.jitter}")
        check(0 <= self.loss < 1, f"loss must be a share in [0, 1), got {self.loss}")
        check(self.retransmit is None or self.retransmit >= 0, "retransmit must be >= 0 s")
        check(self.bandwidth is None or self.bandwidth > 0, "bandwidth must be > 0 bytes/s")
        if self.flap_every is not None:
            check(self.flap_every > 0, f"flap_every must be > 0 s, got {self.flap_every}")
            check(0 < self.down < self.flap_every, "flap_down must be in (0, flap_every)")
            check(self.flap_for is None or self.flap_for > 0, "flap_for must be > 0 s")

    @property
    def rto(self) -> float:
        """How much later a lost segment arrives (its retransmission)."""
        return self.retransmit if self.retransmit is not None else 2 * self.delay + MIN_RTO

    @property
    def down(self) -> float:
        """How long each cut of a flap lasts."""
        assert self.flap_every is not None
        return self.flap_down if self.flap_down is not None else self.flap_every / 2

    def read_size(self, chunk: int) -> int:
        """Bytes read at a time: under a bandwidth cap at most about 5 ms of it (at least one
        segment), so that one big read does not leave as one late burst."""
        if self.bandwidth is None:
            return chunk
        return max(SEGMENT, min(chunk, int(self.bandwidth * 0.005)))

    def shaper(self, connection: int, up: bool) -> Shaper:
        return Shaper(self, random.Random(f"{self.seed}/{connection}/{'up' if up else 'down'}"))

    def flap_at(self, elapsed: float) -> tuple[bool, float | None]:
        """Whether a flapping link is down `elapsed` s after the relay started, and when (s
        after the start) that changes next (None: never again)."""
        if self.flap_every is None:
            return False, None
        if self.flap_for is not None and elapsed >= self.flap_for:
            return False, None
        n, into = divmod(elapsed, self.flap_every)
        if into < self.down:
            return True, n * self.flap_every + self.down
        nxt = (n + 1) * self.flap_every
        return False, nxt if self.flap_for is None or nxt < self.flap_for else None


class Shaper:
    """One direction of one connection: when each chunk may be passed on (see the module)."""

    def __init__(self, faults: LinkFaults, rng: random.Random) -> None:
        self.faults = faults
        self.rng = rng
        self.last_due = 0.0  # the previous chunk's release: nothing overtakes it
        self.link_free = 0.0  # when the bottleneck has serialised the previous chunk
        self.retransmits = 0  # chunks that lost a segment and waited for its resend

    def due(self, now: float, size: int) -> float:
        """When a chunk of `size` bytes that arrived at `now` (monotonic s) goes out."""
        f = self.faults
        start = now
        if f.bandwidth is not None:
            start = max(now, self.link_free) + size / f.bandwidth
            self.link_free = start
        late = f.delay + (self.rng.uniform(-f.jitter, f.jitter) if f.jitter else 0.0)
        if f.loss:
            segments = max(1, math.ceil(size / SEGMENT))
            if self.rng.random() < 1.0 - (1.0 - f.loss) ** segments:
                late += f.rto
                self.retransmits += 1
        self.last_due = max(start + late, self.last_due)
        return self.last_due
