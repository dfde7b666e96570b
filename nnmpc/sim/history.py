"""The per-sample time series of a run (``timeseries.npz``)."""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nnmpc.io import atomic_write_bytes

__all__ = ["History"]


@dataclass
class History:
    """Per-sample rows of named values, packed into contiguous blocks every ``block`` samples
    (so a long run costs its raw float64 data, not one small array object per value)."""

    rows: dict[str, list] = field(default_factory=dict)
    blocks: dict[str, list] = field(default_factory=dict)
    block: int = 500

    def add(self, **values: Any) -> None:
        for k, v in values.items():
            if hasattr(v, "detach"):
                v = v.detach().cpu().numpy()
            row = self.rows.setdefault(k, [])
            row.append(np.array(v, dtype=np.float64))
            if len(row) >= self.block:
                self.blocks.setdefault(k, []).append(np.stack(row))
                row.clear()

    def __len__(self) -> int:
        """Samples completed by every series."""
        return min((self.count(k) for k in self.rows), default=0)

    def count(self, key: str) -> int:
        return sum(len(b) for b in self.blocks.get(key, [])) + len(self.rows.get(key, []))

    def arrays(self, samples: int | None = None) -> dict[str, np.ndarray]:
        """Every series as one array (T, ...), cut to the first ``samples`` (default: the samples
        completed by all series, so an interrupt mid-sample leaves no ragged series)."""
        n = len(self) if samples is None else samples
        out = {}
        for k, row in self.rows.items():
            parts = list(self.blocks.get(k, []))
            if row:
                parts.append(np.stack(row))
            out[k] = np.concatenate(parts)[:n]
        return out

    def save(self, path: Path, arrays: dict[str, np.ndarray] | None = None) -> None:
        """Write ``arrays`` (default: :meth:`arrays`) to ``path`` atomically (npz, compressed)."""
        buf = io.BytesIO()
        np.savez_compressed(buf, **(self.arrays() if arrays is None else arrays))  # type: ignore[arg-type]
        atomic_write_bytes(path, buf.getvalue())
