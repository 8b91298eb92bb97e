"""Read a Rerun recording back with the real SDK (rerun.chunk.RrdReader), for the daemon's
end-to-end telemetry tests: per entity, the row times and each component's values, in time
order."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader


class Entity:
    """The temporal rows of one entity, sorted by the ``t`` timeline."""

    def __init__(self, t_ns: list[int], components: dict[str, list]) -> None:
        order = np.argsort(np.asarray(t_ns, dtype=np.int64), kind="stable")
        self.t = np.asarray(t_ns, dtype=np.int64)[order] * 1e-9  # s
        self.components = {k: [v[i] for i in order] for k, v in components.items()}

    def __len__(self) -> int:
        return self.t.size

    def scalars(self) -> np.ndarray:
        """Scalars rows -> (n,) for one series, (n, k) for k series."""
        rows = np.array(self.components["Scalars:scalars"], dtype=float)
        return rows[:, 0] if rows.shape[1] == 1 else rows


def read_entities(path: Path) -> dict[str, Entity]:
    """entity path -> its temporal rows (static chunks are left out)."""
    t: dict[str, list[int]] = defaultdict(list)
    comps: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for ch in RrdReader(path).stream():
        if ch.is_static:
            continue
        batch = ch.to_record_batch()
        t[ch.entity_path].extend(batch.column("t").cast(pa.int64()).to_pylist())
        for name in batch.schema.names:
            if ":" in name:
                comps[ch.entity_path][name].extend(batch.column(name).to_pylist())
    return {e: Entity(t[e], comps[e]) for e in t}


def events(ents: dict[str, Entity]) -> list[tuple[float, str, str]]:
    """/events as (t, text, level) in time order."""
    ev = ents["/events"]
    return [(float(t), x[0], lv[0]) for t, x, lv in zip(ev.t, ev.components["TextLog:text"],
                                                        ev.components["TextLog:level"])]
