"""Progress on stderr for the command line and the application layer (never the core).

One :class:`Reporter` per command. On a terminal (``stream.isatty()``) a step with a known
number of parts (figures, sweep cases) is one line redrawn in place as a bar with an ETA; in a
log (a file or a pipe) every update is a plain line of its own, so nothing is lost and nothing
needs a terminal to read. ``quiet`` silences everything.

::

    rep = Reporter()
    rep.line("[experiment1] initial law: ...")            # a plain line, always
    with rep.steps("[experiment1] figures", 5) as step:   # bar on a terminal, lines in a log
        for name in names:
            draw(name)
            step(name)
"""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from typing import Callable, Iterator, TextIO

__all__ = ["Reporter", "eta_text", "bar_text"]

_BAR_WIDTH = 24


def eta_text(done: int, total: int, elapsed: float) -> str:
    """``"elapsed 12 s, ETA 30 s"`` from ``done`` of ``total`` parts after ``elapsed`` seconds
    (the mean time per part so far times the parts left; no ETA before the first part)."""
    text = f"elapsed {_seconds(elapsed)}"
    if 0 < done < total:
        text += f", ETA {_seconds(elapsed / done * (total - done))}"
    return text


def bar_text(done: int, total: int, width: int = _BAR_WIDTH) -> str:
    """``"[#########---------------]  9/24"``."""
    filled = 0 if total <= 0 else round(width * min(done, total) / total)
    digits = len(str(total))
    return f"[{'#' * filled}{'-' * (width - filled)}] {done:>{digits}}/{total}"


def _seconds(s: float) -> str:
    if s < 10:
        return f"{s:.1f} s"
    if s < 120:
        return f"{s:.0f} s"
    return f"{int(s // 60)} min {int(s % 60):02d} s"


class Reporter:
    """Lines and bars on ``stream`` (default ``sys.stderr``).

    Args:
        stream: where to write; a bar is drawn in place only if ``stream.isatty()``.
        quiet: print nothing.
        tty: force the terminal (True) or log (False) style; None: ask the stream.
    """

    def __init__(self, stream: TextIO | None = None, *, quiet: bool = False, tty: bool | None = None):
        self.stream = stream if stream is not None else sys.stderr
        self.quiet = quiet
        if tty is None:
            isatty = getattr(self.stream, "isatty", None)
            tty = bool(isatty and isatty())
        self.tty = tty
        self._open = False  # a bar line is drawn and not yet ended by a newline

    def _write(self, text: str) -> None:
        self.stream.write(text)
        self.stream.flush()

    def line(self, text: str) -> None:
        """One plain line (ends a bar drawn in place first)."""
        if self.quiet:
            return
        if self._open:
            self._write("\n")
            self._open = False
        self._write(text + "\n")

    def status(self, text: str) -> None:
        """Redraw the in-place line on a terminal; a plain line in a log."""
        if self.quiet:
            return
        if self.tty:
            self._write("\r\x1b[2K" + text)
            self._open = True
        else:
            self.line(text)

    def end(self) -> None:
        """End an in-place line (a newline on a terminal; nothing in a log)."""
        if self._open and not self.quiet:
            self._write("\n")
        self._open = False

    @contextmanager
    def steps(self, label: str, total: int) -> Iterator[Callable[[str], None]]:
        """A step of ``total`` parts; the yielded ``done(name)`` reports one part finished.

        On a terminal: ``label [####----] 2/5 fig2, elapsed 1.2 s, ETA 1.8 s`` redrawn in
        place, then a final line with the total time. In a log: ``label 2/5 fig2 (0.6 s),
        elapsed 1.2 s, ETA 1.8 s`` per part.
        """
        start = last = time.perf_counter()
        count = 0
        if self.tty:
            self.status(f"{label} {bar_text(0, total)}")

        def done(name: str = "") -> None:
            nonlocal count, last
            count += 1
            now = time.perf_counter()
            took, elapsed = now - last, now - start
            last = now
            if self.tty:
                self.status(f"{label} {bar_text(count, total)} {name}, {eta_text(count, total, elapsed)}")
            else:
                self.line(f"{label} {count}/{total} {name} ({_seconds(took)}), {eta_text(count, total, elapsed)}")

        try:
            yield done
        finally:
            if self.tty:
                self.end()
            self.line(f"{label}: {count} of {total} done in {_seconds(time.perf_counter() - start)}")


class _LineStream:
    """A text stream that hands each complete line to ``log`` (for :func:`log_reporter`)."""

    def __init__(self, log: Callable[[str], None]):
        self._log, self._buf = log, ""

    def write(self, text: str) -> None:
        self._buf += text
        while "\n" in self._buf:
            head, self._buf = self._buf.split("\n", 1)
            self._log(head)

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return False


def log_reporter(log: Callable[[str], None] | None) -> Reporter:
    """A log-style :class:`Reporter` whose lines go to ``log`` (None: silent)."""
    if log is None:
        return Reporter(_LineStream(lambda line: None), quiet=True, tty=False)
    return Reporter(_LineStream(log), tty=False)
