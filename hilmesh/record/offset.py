"""The clock offset between two sites' recordings, from the messages both recorded.

A message published once (its Zenoh timestamp and payload the same wherever it arrives) is
received at site A at `a` on A's clock and at site B at `b` on B's clock, so `b - a` is the
offset of B's clock from A's plus the delay from the publisher's site to B's minus that to A's.
A message from A's side gives `offset + d(A->B)`, one from B's side `offset - d(B->A)`: like
NTP's exchange, the two directions together give `offset = (from A + from B) / 2` when the link
is as quick both ways. Each recorder stamps a message when its callback runs, which on a busy
host adds milliseconds at either end, so the typical (median) difference of each direction is
used, not the extreme one. A step's `k` goes both ways every step (the sim host's inputs out,
the coordinator's outputs back), so a run has thousands of such pairs.

Which side a message comes from is told by its topic (its publisher's site, from the rig);
without that, topics are split where their typical differences are furthest apart.
"""

from __future__ import annotations

import statistics
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

Pair = tuple[str, int, int]
"""(topic, receive time at A, receive time at B), ns on each site's own clock."""


@dataclass(frozen=True)
class Offset:
    """B's clock minus A's (ns), the link's quickest one-way delay (ns), how it was found."""

    offset_ns: int
    delay_ns: int | None
    pairs: int
    method: str

    def as_metadata(self, prefix: str = "") -> dict[str, str]:
        return {
            f"{prefix}offset_ns": str(self.offset_ns),
            f"{prefix}delay_ns": "" if self.delay_ns is None else str(self.delay_ns),
            f"{prefix}pairs": str(self.pairs),
            f"{prefix}method": self.method,
        }


def _sides(pairs: Iterable[Pair]) -> tuple[list[int], list[int]]:
    """Differences `b - a` of the topics from A's side, and of those from B's side."""
    by_topic: dict[str, list[int]] = {}
    for topic, a, b in pairs:
        by_topic.setdefault(topic, []).append(b - a)
    if not by_topic:
        return [], []
    typical = {t: statistics.median(d) for t, d in by_topic.items()}
    ordered = sorted(typical, key=typical.__getitem__)
    # The widest gap between neighbouring topics' typical differences splits the two sides.
    gaps = [typical[ordered[i + 1]] - typical[ordered[i]] for i in range(len(ordered) - 1)]
    if not gaps:
        return [d for diffs in by_topic.values() for d in diffs], []
    cut = max(range(len(gaps)), key=gaps.__getitem__) + 1
    if gaps[cut - 1] <= 0:
        return [d for diffs in by_topic.values() for d in diffs], []
    low, high = ordered[:cut], ordered[cut:]
    return [d for t in high for d in by_topic[t]], [d for t in low for d in by_topic[t]]


def estimate_offset(pairs: Iterable[Pair], sides: Mapping[str, str] | None = None) -> Offset:
    """B's clock minus A's from messages both recorded.

    `sides` may say which site published each topic ("a" or "b"); without it the topics are
    split by their typical difference. With messages one way only, the offset also holds the
    link's delay (reported as method "one-way", delay None)."""
    pairs = list(pairs)
    if not pairs:
        return Offset(0, None, 0, "none: no message recorded at both sites")
    if sides is not None:
        from_a = [b - a for t, a, b in pairs if sides.get(t) == "a"]
        from_b = [b - a for t, a, b in pairs if sides.get(t) == "b"]
    else:
        from_a, from_b = _sides(pairs)
    if from_a and from_b:
        hi, lo = statistics.median(from_a), statistics.median(from_b)
        used = len(from_a) + len(from_b)
        return Offset(round((hi + lo) / 2), round((hi - lo) / 2), used, "exchange")
    one = from_a or from_b
    return Offset(round(statistics.median(one)), None, len(one), "one-way")
