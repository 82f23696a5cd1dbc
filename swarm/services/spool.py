"""Rows of numbers a run collects for as long as it runs, in bounded memory.

A `RowSpool` buffers fixed-width float64 rows in one preallocated block; a full block is appended to
its file (raw little-endian float64, C order) and the block reused. `table()` reads everything back
once, when the run writes states.npz. Without a file it keeps its blocks in memory (unit tests).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

BLOCK_ROWS = 4096


class RowSpool:
    """Fixed-width float64 rows in one reused block, spilled to a file when full (kept in memory without one)."""

    def __init__(self, width: int, path: Path | None = None, block_rows: int = BLOCK_ROWS):
        if width < 1 or block_rows < 1:
            raise ValueError("a spool needs width >= 1 and block_rows >= 1")
        self.width = int(width)
        self.path = path
        self._block = np.empty((int(block_rows), self.width))
        self._filled = 0
        self._kept: list[np.ndarray] = []  # full blocks, without a file
        self.rows = 0
        if path is not None:
            path.unlink(missing_ok=True)  # a restarted supervisor starts its own spool

    def append(self, rows: np.ndarray) -> None:
        """rows: (k, width) or (width,)."""
        rows = np.asarray(rows, float).reshape(-1, self.width)
        while len(rows):
            take = min(len(rows), len(self._block) - self._filled)
            self._block[self._filled:self._filled + take] = rows[:take]
            self._filled += take
            self.rows += take
            rows = rows[take:]
            if self._filled == len(self._block):
                self._spill()

    def _spill(self) -> None:
        full = self._block[: self._filled]
        if self.path is None:
            self._kept.append(full.copy())
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path, "ab") as f:
                f.write(np.ascontiguousarray(full, dtype="<f8").tobytes())
        self._filled = 0

    def table(self) -> np.ndarray:
        """(rows, width) every row appended, in order."""
        parts = list(self._kept)
        if self.path is not None and self.path.exists():
            parts.insert(0, np.fromfile(self.path, dtype="<f8").reshape(-1, self.width))
        parts.append(self._block[: self._filled])
        return np.vstack(parts) if parts else np.zeros((0, self.width))

    def discard_file(self) -> None:
        """Remove the file (once its rows are written elsewhere); the spool is empty afterwards."""
        if self.path is not None:
            self.path.unlink(missing_ok=True)
            self.path = None
        self._kept.clear()
        self._filled = 0
        self.rows = 0

    def column(self, index: int) -> np.ndarray:
        """(rows,) one column of table()."""
        return self.table()[:, index]


__all__ = ["BLOCK_ROWS", "RowSpool"]
