"""Reading a Rerun recording back (with Rerun's own reader), e.g. to check what it holds.

Usage::

    rows = read_rrd("first.rrd")          # {entity path: [row, ...]} of the first recording
    rows["/actor-0/coverage/step"][0]     # {"step": 0, "wall_time": ..., "Scalars:scalars": [..]}
"""

from __future__ import annotations

import os

import pyarrow as pa
import rerun as rr


def read_rrd(path: str | os.PathLike[str]) -> dict[str, list[dict]]:
    """Every row of the file's first recording, per entity path, static rows included; time
    columns as integers (ns for timestamps). Row order is the file's, not time order."""
    out: dict[str, list[dict]] = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        batch = chunk.to_record_batch()
        cols = {}
        for name, col in zip(batch.schema.names, batch.columns, strict=True):
            if name == "rerun.controls.RowId":
                continue
            if pa.types.is_timestamp(col.type) or pa.types.is_duration(col.type):
                col = col.cast(pa.int64())
            cols[name] = col.to_pylist()
        rows = out.setdefault(chunk.entity_path, [])
        for i in range(batch.num_rows):
            rows.append({k: v[i] for k, v in cols.items()})
    return out


def recordings(path: str | os.PathLike[str]) -> list[str]:
    """The recording ids in the file."""
    return [r.recording_id for r in rr.chunk.RrdReader(path).recordings()]
