"""`hilmesh log merge`: the recordings of a rig's sites as one MCAP, on one timeline.

Each site's recorder stamps what it receives with its own clock. The first file is the
reference; every other file's clock offset from it is estimated from the messages both
recorded (`hilmesh.record.offset`) and taken off its receive times. A message recorded at
several sites (same topic, Zenoh timestamp and payload) is written once, at its earliest
corrected time, usually its own site's; every other message of every file is written, in
corrected-time order. The offsets, how they were found and the counts are in the metadata
record `hilmesh.merge`; the reference's metadata and attachments (rig, law, stations) are
copied, so `hilmesh analyze` reads the merged file like a single site's.
"""

from __future__ import annotations

import hashlib
import heapq
import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from mcap.writer import CompressionType, Writer

from hilmesh.errors import HilmeshError
from hilmesh.record.offset import Offset, estimate_offset
from hilmesh.record.reader import Log, LogMessage
from hilmesh.rig.sites import node_name, sites_of

if TYPE_CHECKING:
    from hilmesh.rig import Rig

MERGE_METADATA = "hilmesh.merge"
_Id = tuple[str, int, bytes]


def _identity(m: LogMessage) -> _Id:
    """What makes two recordings' copies one message: topic, sender's timestamp, payload."""
    return (m.topic, m.publish_time, hashlib.blake2b(m.payload, digest_size=8).digest())


def site_name(log: Log, fallback: str) -> str:
    return log.metadata_dict().get("hilmesh.site", {}).get("site") or fallback


def _received(log: Log) -> dict[_Id, int]:
    """Each message's identity -> its first receive time (alive/ changes are each recorder's
    own and never shared)."""
    out: dict[_Id, int] = {}
    for m in log.iter_messages(decode=False):
        if "/alive/" not in m.topic:
            out.setdefault(_identity(m), m.log_time)
    return out


def _rig(log: Log) -> Rig | None:
    """The rig a recording attached (its TOML), if it reads."""
    from hilmesh.configfile.read import parse_toml
    from hilmesh.rig import rig_from_dict

    for a in log.attachments():
        if a.media_type == "application/toml":
            try:
                return rig_from_dict(parse_toml(a.data.decode(), a.name), a.name)
            except (HilmeshError, UnicodeDecodeError):
                return None
    return None


def _publisher_site(rig: Rig, topic: str) -> str | None:
    """The site whose node publishes `topic` (None: unknown or several)."""
    from hilmesh.mesh.keys import InvalidKey, parse_key

    try:
        info = parse_key(topic)
    except InvalidKey:
        return None
    owner = {"sim_in": "simhost", "sim_out": "coordinator", "sim_model": "coordinator"}
    owner |= {"sim_state": "coordinator", "cmd": "coordinator", "meas": f"station:{info.name}"}
    node = owner.get(info.kind, info.name if info.kind in ("event", "stats") else "")
    if node.startswith("station:") or node in ("simhost", "coordinator"):
        found = sites_of(rig, node)
        return found[0] if len(found) == 1 else None
    site = node.rpartition("-")[2]  # recorder-<site>, view-<site>
    return site if site in rig.sites and node_name(node.rpartition("-")[0], site) == node else None


def offsets(logs: Sequence[Log], sites: Sequence[str]) -> list[Offset]:
    """Each file's clock minus the first file's (the first: 0)."""
    ref = _received(logs[0])
    rig = _rig(logs[0])
    out = [Offset(0, 0, 0, "reference")]
    for log, site in zip(logs[1:], sites[1:], strict=True):
        theirs = _received(log)
        pairs = [(i[0], ref[i], t) for i, t in theirs.items() if i in ref]
        sides = None
        if rig is not None and rig.sites:
            where = {topic: _publisher_site(rig, topic) for topic, _, _ in pairs}
            named = {sites[0]: "a", site: "b"}
            sides = {t: named[s] for t, s in where.items() if s in named}
        out.append(estimate_offset(pairs, sides))
    return out


@dataclass
class MergeReport:
    out: Path
    sites: list[str]
    offsets: list[Offset]
    messages: int = 0
    duplicates: int = 0
    per_file: list[int] = field(default_factory=list)

    def line(self) -> str:
        parts = [
            f"{s} {o.offset_ns / 1e6:+.3f} ms ({o.method}, {o.pairs} shared)"
            for s, o in zip(self.sites[1:], self.offsets[1:], strict=True)
        ]
        return (
            f"{self.messages} messages from {len(self.sites)} recordings ({self.duplicates} "
            f"seen at more than one site, written once) -> {self.out}; clocks against "
            f"{self.sites[0]}: {'; '.join(parts) or 'none'}"
        )


def _stream(log: Log, index: int, offset_ns: int) -> Iterator[tuple[int, int, int, LogMessage]]:
    """A file's messages by corrected time (file, then place in file, break ties)."""
    for n, m in enumerate(log.iter_messages(order="log_time", decode=False)):
        yield m.log_time - offset_ns, index, n, m


def merge(files: Sequence[str | Path], out: str | Path) -> MergeReport:
    """Write `files` (one site's recording each) as one MCAP at `out`."""
    if not files:
        raise HilmeshError("log merge: name the recordings to merge")
    target = Path(out)
    if any(Path(f).resolve() == target.resolve() for f in files):
        raise HilmeshError(f"log merge: the output {target} is one of the inputs")
    logs = [Log(f) for f in files]
    sites = [site_name(log, Path(f).stem) for log, f in zip(logs, files, strict=True)]
    found = offsets(logs, sites)
    report = MergeReport(target, sites, found, per_file=[0] * len(logs))
    tmp = target.with_name(target.name + ".part")
    with open(tmp, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD)
        writer.start(profile="", library="hilmesh log merge")
        _copy_metadata(writer, logs, sites)
        channels: dict[str, int] = {}
        infos = [log.channels() for log in logs]
        seen: dict[_Id, int] = {}
        streams = [
            _stream(log, i, o.offset_ns) for i, (log, o) in enumerate(zip(logs, found, strict=True))
        ]
        for t, i, _, m in heapq.merge(*streams):
            report.per_file[i] += 1
            ident = _identity(m)
            if "/alive/" not in m.topic and ident in seen:
                report.duplicates += 1
                continue
            if "/alive/" not in m.topic:
                seen[ident] = t
            cid = channels.get(m.topic)
            if cid is None:
                info = infos[i][m.channel_id]
                meta = {**info.metadata, "site": sites[i]}
                cid = writer.register_channel(m.topic, info.encoding, 0, meta)
                channels[m.topic] = cid
            writer.add_message(cid, max(t, 0), m.payload, m.publish_time, m.sequence)
            report.messages += 1
        meta = {"files": json.dumps([str(f) for f in files]), "sites": json.dumps(sites)}
        meta["reference"] = sites[0]
        meta["messages"] = str(report.messages)
        meta["duplicates"] = str(report.duplicates)
        for site, o, n in zip(sites, found, report.per_file, strict=True):
            meta.update(o.as_metadata(f"{site}."))
            meta[f"{site}.messages"] = str(n)
        writer.add_metadata(MERGE_METADATA, meta)
        writer.finish()
    tmp.replace(target)
    return report


def _copy_metadata(writer: Writer, logs: Sequence[Log], sites: Sequence[str]) -> None:
    """The reference's metadata and attachments as they are; the others' site and host."""
    for name, data in logs[0].metadata():
        writer.add_metadata(name, data)
    for a in logs[0].attachments():
        writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
    for log, site in zip(logs[1:], sites[1:], strict=True):
        md = log.metadata_dict()
        for name in ("hilmesh.site", "hilmesh.host"):
            if name in md:
                writer.add_metadata(f"{name}.{site}", md[name])
