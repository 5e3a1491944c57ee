"""The session's protocol log: every instrument exchange, the app's messages and Python warnings, in one file."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

PROTOCOL_LOG = "protocol.log"


class _LogFile(logging.FileHandler):
    """The protocol log's file; a write that fails (a full disk) is noted once on stderr, never a traceback."""

    _warned = False

    def handleError(self, record: logging.LogRecord) -> None:
        if not self._warned:
            self._warned = True
            import sys

            try:
                sys.stderr.write(f"labrig: could not write to {self.baseFilename} (disk full?); the journal is "
                                 "still the record of every step\n")
            except OSError:
                pass


@contextmanager
def protocol_log(path: Path) -> Iterator[None]:
    """Keep every instrument exchange (drivers, DEBUG), the app's messages (INFO) and Python warnings (such as
    a camera's near-miss settings) in the session's log."""
    handler = _LogFile(path, encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    # labrig.drivers propagates into labrig's handler; only its level is raised, so no line is written twice.
    levels = [(logging.getLogger("labrig.drivers"), logging.DEBUG), (logging.getLogger("labrig"), logging.INFO),
              (logging.getLogger("py.warnings"), logging.WARNING)]  # e.g. a camera's near-miss frame rate
    with_handler = [logging.getLogger("labrig"), logging.getLogger("py.warnings")]
    logging.captureWarnings(True)
    previous = [logger.level for logger, _ in levels]
    for logger, level in levels:
        logger.setLevel(level)
    for logger in with_handler:
        logger.addHandler(handler)
    try:
        yield
    finally:
        for logger in with_handler:
            logger.removeHandler(handler)
        for (logger, _), level in zip(levels, previous):
            logger.setLevel(level)
        logging.captureWarnings(False)
        handler.close()
