"""RowSpool: rows collected for a whole run in one fixed block of memory, the rest in its file."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.services.spool import RowSpool


@pytest.mark.parametrize("on_disk", [True, False])
def test_every_row_comes_back_in_order_across_blocks(tmp_path, on_disk):
    spool = RowSpool(3, tmp_path / "rows.spool" if on_disk else None, block_rows=4)
    rows = np.arange(3 * 23, dtype=float).reshape(23, 3)
    spool.append(rows[:1])
    spool.append(rows[1:10])  # across two block boundaries at once
    for row in rows[10:]:
        spool.append(row)
    np.testing.assert_array_equal(spool.table(), rows)
    np.testing.assert_array_equal(spool.column(1), rows[:, 1])
    assert spool.rows == 23


def test_on_disk_the_memory_is_one_block_whatever_the_rows(tmp_path):
    path = tmp_path / "rows.spool"
    spool = RowSpool(10, path, block_rows=64)
    block = spool._block
    for tick in range(1000):
        spool.append(np.full((4, 10), float(tick)))
    assert spool._block is block and spool._kept == []  # nothing grows in memory
    assert path.stat().st_size == (4000 // 64) * 64 * 10 * 8
    table = spool.table()
    assert table.shape == (4000, 10) and table[-1, 0] == 999.0
    spool.discard_file()
    assert not path.exists() and spool.table().shape == (0, 10)


def test_a_new_spool_on_an_old_file_starts_empty(tmp_path):
    path = tmp_path / "rows.spool"
    first = RowSpool(2, path, block_rows=1)
    first.append(np.ones((3, 2)))
    assert RowSpool(2, path).table().shape == (0, 2)
    with pytest.raises(ValueError):
        RowSpool(0)
