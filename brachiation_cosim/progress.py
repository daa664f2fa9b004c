"""Progress of the commands' long steps on stderr: tqdm bars on a terminal, a line otherwise.

Library code reports its stages through :func:`bar` and :func:`note`; both do nothing until
a command has called :func:`configure`, so the Python API (:mod:`brachiation_cosim.api`)
and the tests stay silent unless they ask. On a terminal a stage with a count shows a tqdm
bar that disappears when it is done; on a pipe or a log file each stage writes one line
when it ends (``brachiation-cosim: closed loop: 425 samples, grasps 5, 0.52 s``). The
``--quiet`` option of the commands turns both off.

Example
-------
>>> from brachiation_cosim import progress
>>> with progress.bar(3, "planning the swings", "swing") as swings:  # doctest: +SKIP
...     for _ in range(3):
...         swings.update()
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import IO, Any

__all__ = ["bar", "configure", "enabled", "note", "reporting", "stage"]

#: The prefix of every line.
PREFIX = "brachiation-cosim: "

_enabled = False
_stream: IO[str] = sys.stderr


def configure(quiet: bool = False, stream: IO[str] | None = None) -> None:
    """Turn progress on (or off with ``quiet``) for this process, on ``stream`` (stderr)."""
    global _enabled, _stream
    _enabled = not quiet
    _stream = sys.stderr if stream is None else stream


@contextmanager
def reporting(quiet: bool = False, stream: IO[str] | None = None) -> Iterator[None]:
    """:func:`configure` for the length of a ``with`` block, then the previous state again
    (a command run in-process leaves the library silent behind it)."""
    global _enabled, _stream
    previous = (_enabled, _stream)
    configure(quiet, stream)
    try:
        yield
    finally:
        _enabled, _stream = previous


def enabled() -> bool:
    """Whether progress is reported."""
    return _enabled


def _terminal() -> bool:
    isatty = getattr(_stream, "isatty", None)
    return bool(isatty and isatty())


def note(message: str) -> None:
    """One line of progress (when enabled), e.g. the end of a stage without a count."""
    if _enabled:
        print(PREFIX + message, file=_stream, flush=True)


class _Bar:
    """A stage with a count: a tqdm bar on a terminal, one line at its end otherwise."""

    def __init__(self, total: int | None, description: str, unit: str) -> None:
        self.description, self.unit = description, unit
        self.count = 0
        self.details: dict[str, Any] = {}
        self._started = time.perf_counter()
        self._tqdm = None
        if _enabled and _terminal():
            from tqdm import tqdm

            self._tqdm = tqdm(
                total=total, desc=description, unit=unit, file=_stream, leave=False,
                dynamic_ncols=True,
            )

    def update(self, count: int = 1) -> None:
        self.count += count
        if self._tqdm is not None:
            self._tqdm.update(count)

    def set(self, **details: Any) -> None:
        """Numbers shown beside the count (``grasps=2``) and in the closing line."""
        self.details.update(details)
        if self._tqdm is not None:
            self._tqdm.set_postfix(details, refresh=False)

    def close(self) -> None:
        if self._tqdm is not None:
            self._tqdm.close()
            self._tqdm = None
        if _enabled:
            parts = [f"{self.count} {self.unit}{'' if self.count == 1 else 's'}"]
            parts += [f"{name} {value}" for name, value in self.details.items()]
            elapsed = time.perf_counter() - self._started
            note(f"{self.description}: {', '.join(parts)}, {elapsed:.2f} s")


@contextmanager
def stage(description: str) -> Iterator[None]:
    """A stage without a count: one line when it ends (``analysis: 1.20 s``)."""
    started = time.perf_counter()
    yield
    note(f"{description}: {time.perf_counter() - started:.2f} s")


@contextmanager
def bar(total: int | None, description: str, unit: str) -> Iterator[_Bar]:
    """A stage of ``total`` steps of ``unit`` (singular noun); closed, and reported, on exit.

    A stage left by an exception reports nothing more than its bar: the error says why.
    """
    stage = _Bar(total, description, unit)
    try:
        yield stage
    except BaseException:
        if stage._tqdm is not None:
            stage._tqdm.close()
        raise
    stage.close()
