"""Set-up of the processes that run sweep batches; imported first by the fork server that starts them.

Only the fork server (and so every worker it forks) imports this module, through
`set_forkserver_preload` in `fuelsim.pipeline.sweep`; never import it elsewhere: it changes signal
handling for the whole process.

- Ctrl-C reaches every process of the terminal's group. Here it is ignored from the first moment, so
  a worker interrupted while it starts cannot die and break the pool: the main process handles it
  (it finishes the batch in hand, keeps the journal and exits 130).
- A process whose parent dies exits within `WATCH_SECONDS`: the fork server when the main process
  is gone (kill -9 of `fuelsim run`), each worker when the fork server is gone. Nothing is left
  running, on any platform (the parent id is polled; no Linux-only parent-death signal).
"""

from __future__ import annotations

import os
import signal
import threading
import time

WATCH_SECONDS = 0.5


def exit_with_parent(period_s: float = WATCH_SECONDS) -> None:
    """Start a daemon thread that ends this process as soon as its parent has died (re-parented)."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(period_s)
        os._exit(1)  # the parent is gone: nobody reads our results any more

    threading.Thread(target=watch, name="fuelsim-parent-watch", daemon=True).start()


signal.signal(signal.SIGINT, signal.SIG_IGN)
exit_with_parent()  # the fork server's own watch (threads do not survive into the forked workers)

import fuelsim.pipeline.sweep  # noqa: E402, F401  (the workers' code, imported once, before any fork)
