"""`python -m swarm.analysis.runner CASE.json`: fly one study run (swarm.analysis.cases.run_case) and
leave its row in the run directory (row.json). Started and watched by swarm.analysis.executor; it
shuts its swarm down on SIGTERM, and by itself when the process that started it is gone."""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

PARENT_CHECK_S = 0.5


def _interrupt(_signum, _frame) -> None:
    raise KeyboardInterrupt  # unwinds through run_case, whose `finally` shuts the swarm down


def _watch_parent(parent_pid: int) -> None:
    """An orphaned run (its dask worker was lost) stops instead of flying on for nobody."""
    while True:
        time.sleep(PARENT_CHECK_S)
        if os.getppid() != parent_pid:
            os.kill(os.getpid(), signal.SIGTERM)
            return


def main(argv: list[str]) -> int:
    from swarm.analysis.cases import case_from_dict, run_case
    from swarm.analysis.executor import ROW_FILE

    signal.signal(signal.SIGTERM, _interrupt)
    threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True, name="parent-watch").start()
    case = case_from_dict(json.loads(Path(argv[0]).read_text()))
    try:
        row = run_case(case)
    except KeyboardInterrupt:
        return 130
    path = Path(case.run_dir) / ROW_FILE
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(row, default=str))
    tmp.replace(path)  # whole or absent: the executor never reads half a row
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
