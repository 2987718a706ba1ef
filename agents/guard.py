"""The shell every agent process runs its coroutine in: signals cancel it, errors are one line."""

from __future__ import annotations

import asyncio
import signal
import sys
from collections.abc import Awaitable, Callable

CANCELLED = 143  # exit status after SIGINT/SIGTERM (as if terminated)


def run_guarded(main: Callable[[], Awaitable[int]], errors: tuple[type[BaseException], ...],
                who: str) -> int:
    """``asyncio.run`` of ``main()`` with SIGINT/SIGTERM cancelling it (exit 143) and the
    ``errors`` printed as one line naming ``who`` (exit 2)."""

    async def guarded() -> int:
        task = asyncio.current_task()
        assert task is not None
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, task.cancel)
        try:
            return await main()
        except asyncio.CancelledError:
            return CANCELLED
        except errors as exc:
            print(f"{who}: {exc}", file=sys.stderr)
            return 2

    return asyncio.run(guarded())
