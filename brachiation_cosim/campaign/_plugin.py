"""The worker plugin of the campaign runner (apart, so that only running imports Dask)."""

from __future__ import annotations

import signal
from typing import Any

from distributed import WorkerPlugin

__all__ = ["IgnoreInterrupts"]


class IgnoreInterrupts(WorkerPlugin):
    """Workers ignore SIGINT: a Ctrl-C at the terminal reaches every process of its group;
    the client handles it (journal closed, ``--resume`` message) and shuts the workers down.
    Also applied to workers that join or restart later."""

    name = "brachiation-ignore-sigint"

    def setup(self, worker: Any) -> None:
        try:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        except ValueError:  # not on the worker process's main thread: leave it
            pass
