"""One log format for every `havealook` command: levels, stderr, text or JSON lines.

Results go to stdout; everything else (status lines, warnings, errors) is a log record on stderr.
Text: ``2026-12-18 14:33:01 INFO havealook.cli.store: 12 photos already stored``; with --log-json each
record is one JSON object on its own line: ``{"ts": ..., "level": ..., "logger": ..., "msg": ...}``
(plus ``"exc"`` with the traceback text when there is one).

Verbosity (``-v`` counts +1, ``-q`` counts -1): >= 2 DEBUG, 1 INFO, 0 the default (warnings and
errors from the libraries and the peers, INFO from the commands' status logger ``havealook.cli``), -1 errors
only, <= -2 nothing but the results on stdout.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from typing import TextIO

STATUS_LOGGER = "havealook.cli"  # command status lines: shown by default, hidden with -q
TEXT_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
DATE_FORMAT = "%Y-%m-%d %H:%M:%S"


class JsonFormatter(logging.Formatter):
    """A log record as one JSON object (one line): ts (UTC ISO 8601), level, logger, msg[, exc]."""

    def format(self, record: logging.LogRecord) -> str:
        t = time.gmtime(record.created)
        d = {
            "ts": time.strftime("%Y-%m-%dT%H:%M:%S", t) + f".{int(record.msecs):03d}Z",
            "level": record.levelname,
            "logger": record.name,
            "msg": record.getMessage(),
        }
        if record.exc_info:
            d["exc"] = self.formatException(record.exc_info)
        return json.dumps(d, default=str)


class _StderrHandler(logging.StreamHandler):
    """Writes to the *current* sys.stderr (pytest's capsys swaps it) and clears a progress bar
    first (peer.progress), so a log line is never glued to the end of the bar."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    def emit(self, record: logging.LogRecord) -> None:
        self.stream = sys.stderr
        from peer import progress  # light module: it imports tqdm only when a bar is made

        with progress.clear_bars():
            super().emit(record)


def levels(verbosity: int) -> tuple[int, int]:
    """(root level, status logger level) for a verbosity (-v counts +1, -q counts -1)."""
    if verbosity >= 2:
        return logging.DEBUG, logging.DEBUG
    if verbosity == 1:
        return logging.INFO, logging.INFO
    if verbosity == 0:
        return logging.WARNING, logging.INFO
    if verbosity == -1:
        return logging.ERROR, logging.ERROR
    return logging.CRITICAL + 1, logging.CRITICAL + 1


def setup(verbosity: int = 0, json_lines: bool = False) -> None:
    """Configure the root logger once per process: one stderr handler in the chosen format."""
    root = logging.getLogger()
    for h in list(root.handlers):
        if isinstance(h, _StderrHandler):
            root.removeHandler(h)
    handler = _StderrHandler()
    handler.setFormatter(JsonFormatter() if json_lines else logging.Formatter(TEXT_FORMAT, DATE_FORMAT))
    root.addHandler(handler)
    root_level, status_level = levels(verbosity)
    root.setLevel(root_level)
    logging.getLogger(STATUS_LOGGER).setLevel(status_level)
    logging.captureWarnings(True)  # warnings.warn(...) become WARNING records in the same format


def status(name: str | None = None) -> logging.Logger:
    """The status logger of a command (``havealook.cli.<name>``): INFO lines a user sees by default."""
    return logging.getLogger(STATUS_LOGGER if not name else f"{STATUS_LOGGER}.{name}")


def print_error(prog: str, message: str, json_lines: bool = False, stream: TextIO | None = None) -> None:
    """The one-line error of a failed command: ``havealook CMD: error: MESSAGE`` (or a JSON record)."""
    stream = stream or sys.stderr
    message = " ".join(str(message).split())  # one line, whatever the exception text held
    if json_lines:
        rec = logging.LogRecord(STATUS_LOGGER, logging.ERROR, "", 0, f"{prog}: error: {message}", None, None)
        print(JsonFormatter().format(rec), file=stream, flush=True)
    else:
        print(f"{prog}: error: {message}", file=stream, flush=True)
