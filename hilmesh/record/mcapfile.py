"""One MCAP file of a recording: created with its header records, finished with its summary.

The seam with hilmesh.record.mcaplog: that module owns the queue, the writer thread, the counters
and when a file rotates; this one knows what a file holds at its start (the hilmesh profile,
the file's place in the series, the run's metadata and attachments) and at its end (the
recorder's summary record after every message, then the index), and that both are on the disk
(flush and fsync) before the writer goes on.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO

from mcap.writer import CompressionType, Writer

from hilmesh import __version__
from hilmesh.record.common import Attachment, RecordError

MESSAGE_ENCODING = "msgpack"
PROFILE = ""
LIBRARY = f"hilmesh/{__version__}"
SUMMARY_METADATA = "hilmesh.recorder"
FILE_METADATA = "hilmesh.file"


def create(
    path: Path,
    header: Mapping[str, str],
    metadata: Mapping[str, Mapping[str, str]],
    attachments: Sequence[Attachment],
    chunk_size: int,
    compression: CompressionType,
) -> tuple[IO[bytes], Writer]:
    """A new file at `path` (never one that exists), its header records written and flushed:
    `header` as the FILE_METADATA record, then every `metadata` record and attachment."""
    try:
        stream = open(path, "xb")  # noqa: SIM115 - closed by finish()
    except OSError as exc:
        raise RecordError(f"cannot create {path}: {exc.strerror or exc}") from None
    writer = Writer(stream, chunk_size=chunk_size, compression=compression)
    try:
        writer.start(profile=PROFILE, library=LIBRARY)
        writer.add_metadata(FILE_METADATA, dict(header))
        for name, data in metadata.items():
            writer.add_metadata(name, dict(data))
        now = time.time_ns()
        for att in attachments:
            writer.add_attachment(now, now, att.name, att.media_type, att.data)
        stream.flush()
    except OSError as exc:
        stream.close()
        raise RecordError(f"cannot write {path}: {exc.strerror or exc}") from None
    return stream, writer


def finish(writer: Writer, stream: IO[bytes], summary: Mapping[str, str], fsync: bool) -> int:
    """The summary record after every message, the index, the file on the disk and closed;
    returns its size (bytes). Raises OSError (the caller reports it and drops the file)."""
    writer.flush()  # the open chunk first: the summary record then follows every message
    writer.add_metadata(SUMMARY_METADATA, dict(summary))
    writer.finish()
    stream.flush()
    if fsync:
        os.fsync(stream.fileno())
    size = stream.tell()
    stream.close()
    return size
