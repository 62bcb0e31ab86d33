"""MCAP recording, recovery, replay and analysis of hilmesh runs.

- `mcaplog.McapLog`: the file a run goes into (one writer thread, periodic flush+fsync, rotation);
  `mcapfile`, one file's header records, summary and index.
- `recorder.Recorder`: the `hilmesh record` daemon around it (subscriptions, metadata, counters).
- `reader.Log` / `reader.iter_messages`: reading finished and cut-short files alike.
- `recover.recover`: an indexed file from whatever of a log reached the disk.
- `columns.read_columns`: whole channels as numpy arrays, fast enough for hour-long logs.
- `analysis.compare` / `analysis.analyze`: bias, RMS and bias-removed RMS by step k (thesis 5.2).
- `info`, `export`, `replay`, `plots`: `hilmesh log info|export`, `hilmesh replay`, figures.
"""
