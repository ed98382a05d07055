"""One logging set-up for every depthnet command: the console and the log file get the same lines.

`logging_to` (a context manager around a command) configures the ``depthnet`` logger, which
every module logs under (``logging.getLogger(__name__)``):

* a console handler: INFO on stdout and WARNING and above on stderr (prefixed ``warning:`` /
  ``error:``), or every line on one ``stream`` (the ground station: stderr, because stdout carries
  its JSON lines);
* with ``log_file``, a file handler that gets every line the console shows, with a time stamp
  and the level (the folder is created; the file is rewritten).

The console handler writes through ``tqdm.write``, which clears the open progress bars, writes
the line and draws the bars again, so log lines and bars never share a line. That is what
``tqdm.contrib.logging.logging_redirect_tqdm`` does for a logger's console handler; this handler
does it itself, so it also holds inside progress loops that do not enter that context, and keeps
the two streams apart (``logging_redirect_tqdm`` sends a logger's console output to one stream).

``log.error(..., extra=FILE_ONLY)`` writes a record to the file only: for a CLI that prints its
own error line. `LogWriter` gives code that prints to a text stream (``print(..., file=...)``)
log lines instead.
"""

from __future__ import annotations

import contextlib
import io
import logging
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from tqdm import tqdm

LOGGER_NAME = "depthnet"
FILE_FORMAT = "%(asctime)s [%(levelname)s] %(message)s"
#: ``extra=`` of a record that goes to the log file only
FILE_ONLY = {"console": False}


class _ConsoleFormatter(logging.Formatter):
    """Warnings and errors start with ``warning:`` / ``error:``, once: a message that already
    says so (``error: ...``, ``depthnet SUB: error: ...``) is shown as it is."""

    def format(self, record: logging.LogRecord) -> str:
        msg = super().format(record)
        if record.levelno < logging.WARNING:
            return msg
        level = record.levelname.lower()
        first = msg.split("\n", 1)[0].lower()
        return msg if first.startswith(f"{level}:") or f": {level}: " in first else f"{level}: {msg}"


class ConsoleHandler(logging.Handler):
    """INFO to stdout, WARNING+ to stderr (or everything to ``stream``), around tqdm's bars.

    The streams are looked up when a line is written, so a redirected ``sys.stdout`` is used."""

    def __init__(self, stream: IO[str] | None = None, level: int = logging.NOTSET) -> None:
        super().__init__(level)
        self.stream = stream
        self.setFormatter(_ConsoleFormatter("%(message)s"))
        self.addFilter(lambda record: getattr(record, "console", True))

    def emit(self, record: logging.LogRecord) -> None:
        try:
            msg = self.format(record)
            stream = self.stream or (sys.stderr if record.levelno >= logging.WARNING else sys.stdout)
            tqdm.write(msg, file=stream)
            stream.flush()
        except Exception:
            self.handleError(record)


@contextlib.contextmanager
def logging_to(
    log_file: str | Path | None = None,
    *,
    stream: IO[str] | None = None,
    level: int = logging.INFO,
    console: bool = True,
) -> Iterator[logging.Logger]:
    """Console (and ``log_file``) logging of the ``depthnet`` logger while the block runs.

    ``stream``: one console stream for every level (default: stdout / stderr by level);
    ``console=False``: the file only. Nested blocks add their file and keep the one console
    handler. On exit the logger is as it was and the file is closed. Yields the logger.
    """
    logger = logging.getLogger(LOGGER_NAME)
    saved = (list(logger.handlers), logger.level, logger.propagate, logger.disabled)
    added: list[logging.Handler] = []
    if console and not any(isinstance(h, ConsoleHandler) for h in logger.handlers):
        added.append(ConsoleHandler(stream))
    if log_file is not None:
        path = Path(log_file)
        path.parent.mkdir(parents=True, exist_ok=True)
        fh = logging.FileHandler(path, mode="w", encoding="utf-8")
        fh.setFormatter(logging.Formatter(FILE_FORMAT))
        added.append(fh)
    for h in added:
        logger.addHandler(h)
    logger.setLevel(level)
    logger.propagate = False  # one copy on the console, whatever the root logger has
    logger.disabled = False
    # a logging.config.dictConfig (hydra's job logging) disables the loggers that existed before it
    children = [
        lg
        for name, lg in logging.Logger.manager.loggerDict.items()
        if name.startswith(LOGGER_NAME + ".") and isinstance(lg, logging.Logger) and lg.disabled
    ]
    for lg in children:
        lg.disabled = False
    try:
        yield logger
    finally:
        for lg in children:
            lg.disabled = True
        for h in added:
            logger.removeHandler(h)
            h.close()
        logger.handlers[:] = saved[0]
        logger.level, logger.propagate, logger.disabled = saved[1], saved[2], saved[3]


class LogWriter(io.TextIOBase):
    """A text stream whose complete lines become log records of ``logger`` at ``level``."""

    def __init__(self, logger: logging.Logger, level: int = logging.INFO) -> None:
        self.logger, self.level, self._buf = logger, level, ""

    def writable(self) -> bool:
        return True

    def write(self, text: str) -> int:
        self._buf += text
        *lines, self._buf = self._buf.split("\n")
        for line in lines:
            if line.strip():
                self.logger.log(self.level, line)
        return len(text)

    def flush(self) -> None:
        if self._buf.strip():
            self.logger.log(self.level, self._buf)
        self._buf = ""
