"""One log line format for every process: time, level, [process:pid], logger, message."""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

FORMAT = "%(asctime)s.%(msecs)03d %(levelname)-5s [%(proc)s:%(process)d] %(name)s: %(message)s"
DATEFMT = "%H:%M:%S"


class _ProcessName(logging.Filter):
    def __init__(self, name: str):
        super().__init__()
        self.proc = name

    def filter(self, record: logging.LogRecord) -> bool:
        record.proc = self.proc
        return True


def setup_logging(process: str, run_dir: str | os.PathLike | None = None, level: str = "INFO") -> None:
    """Console (stderr) and, with a run folder, an appended ``dronesem.log`` in it."""
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.setLevel(getattr(logging, str(level).upper(), logging.INFO))
    fmt = logging.Formatter(FORMAT, DATEFMT)
    flt = _ProcessName(process)
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if run_dir:
        Path(run_dir).mkdir(parents=True, exist_ok=True)
        handlers.append(logging.FileHandler(Path(run_dir) / "dronesem.log", encoding="utf-8"))
    for h in handlers:
        h.setFormatter(fmt)
        h.addFilter(flt)
        root.addHandler(h)
    # Third-party chatter that would drown the system's own lines.
    for noisy in ("werkzeug", "urllib3", "matplotlib", "PIL", "httpx"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
