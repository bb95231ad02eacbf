"""Reading a rerun recording back from Python (rerun-sdk 0.41), without a viewer.

rerun 0.41 has no ``rerun.dataframe`` any more (its query engine moved to ``datafusion``, which is
not a dependency here); its own chunk reader, :class:`rerun.chunk.RrdReader`, reads an ``.rrd``
file chunk by chunk as Arrow record batches, and that is all this module uses::

    from momagen.io.rerun_read import read_rows
    rows = read_rows("outputs/.../search.rrd")           # every logged row, in file order
    lines = [r for r in rows if r.entity.endswith("/search")]
    lines[0].times["search"], lines[0].values["TextLog:text"]

Each :class:`Row` is one row of one chunk: the entity path, its time on every timeline it was logged
on (static data has none) and its component values (``Archetype:field`` -> value, lists unwrapped
when they hold one item).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rerun.chunk as rrc

_SKIP = ("rerun.controls.RowId", "log_time", "log_tick")


@dataclass(frozen=True)
class Row:
    entity: str
    times: dict[str, int] = field(default_factory=dict)
    values: dict[str, Any] = field(default_factory=dict)

    @property
    def is_static(self) -> bool:
        return not self.times


def read_rows(path: str | Path) -> list[Row]:
    """Every row of the recording (the first recording store of the file), in the order written."""
    rows: list[Row] = []
    for chunk in rrc.RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        timelines = [n for n in chunk.timeline_names if n not in _SKIP]
        columns = {n: batch.column(n) for n in batch.schema.names if n not in _SKIP and n not in timelines}
        times = {n: batch.column(n).cast("int64").to_pylist() for n in timelines}
        values = {n: c.to_pylist() for n, c in columns.items()}
        for k in range(batch.num_rows):
            rows.append(Row(chunk.entity_path, {n: t[k] for n, t in times.items() if t[k] is not None},
                            {n: _one(v[k]) for n, v in values.items() if v[k] is not None}))
    return rows


def blueprint_views(path: str | Path) -> list[str]:
    """The names of the views and containers in the file's blueprint (empty: none was sent)."""
    reader = rrc.RrdReader(str(path))
    names: list[str] = []
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                if name.endswith(":display_name"):
                    names += [_one(v) for v in batch.column(name).to_pylist() if v is not None]
    return names


def _one(value: Any) -> Any:
    return value[0] if isinstance(value, list) and len(value) == 1 else value
