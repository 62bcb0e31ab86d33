"""Display decimation without touching each sample: what was shown and what was not, from k.

The view subscribes with Zenoh ring channels that keep only the latest sample(s) of a key in
Rust; no Python runs per sample, so a view cannot take the step path's interpreter time, and a
display that falls behind simply finds a later sample. Since every step message carries its
step k, what was not shown is counted from the gaps between the steps that were.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class Shown:
    """Per key: the last step shown; totals of steps shown and passed over (display only)."""

    last: dict[str, int] = field(default_factory=dict)
    shown: int = 0
    skipped: int = 0

    def show(self, key: str, k: int) -> None:
        """Step k of `key` is shown; steps since the last one shown were passed over."""
        last = self.last.get(key)
        if last is not None and k > last + 1:
            self.skipped += k - last - 1
        self.last[key] = k  # also when k went back: the run started again, count afresh
        self.shown += 1

    def counters(self) -> dict[str, int]:
        return {"shown": self.shown, "skipped": self.skipped}
