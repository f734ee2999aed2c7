"""Signal handlers for the length of a block: how the rig's run and the telemetry watcher take
Ctrl-C and SIGTERM (each its own way), with what was there before put back after."""

from __future__ import annotations

import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

Handler = Callable[[int, Any], None]
ENDING = (signal.SIGINT, signal.SIGTERM)  # Ctrl-C, and what a supervisor or `kill` sends


@contextmanager
def handled(handler: Handler) -> Iterator[None]:
    """`handler` for Ctrl-C and SIGTERM inside the block, whatever the process inherited (a shell's `cmd &`
    starts it with SIGINT ignored); outside the main thread, where Python sets no handler, the
    signals are left as the caller has them."""
    try:
        previous = {s: signal.signal(s, handler) for s in ENDING}
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
