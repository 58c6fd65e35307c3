"""Child processes (sweep workers, the dataset builder) that start fast and never outlive fuelsim.

Children come from a fork server (a fork of a clean single-threaded process that imported fuelsim
once, through `fuelsim.pipeline.worker_process`; safe although the main process runs threads, e.g.
a progress bar), or are spawned where there is no fork server (Windows). A child whose parent dies
exits within `WATCH_SECONDS`: the fork server when the main process is gone (kill -9), each child
when the fork server is gone. The parent id is polled: no Linux-only parent-death signal.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.context
import os
import signal
import threading
import time

WATCH_SECONDS = 0.5
PRELOAD = ["fuelsim.pipeline.worker_process"]


def exit_with_parent(period_s: float = WATCH_SECONDS) -> None:
    """Start a daemon thread that ends this process as soon as its parent has died (re-parented)."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(period_s)
        os._exit(1)  # the parent is gone: nobody reads our results any more

    threading.Thread(target=watch, name="fuelsim-parent-watch", daemon=True).start()


def child_context() -> multiprocessing.context.BaseContext:
    """The start method of every fuelsim child process (see the module docstring), its fork server
    running."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(PRELOAD)
    _ensure_fork_server()
    return context


def prestart_children() -> None:
    """Start the fork server now, so that its imports overlap whatever this process does next."""
    child_context()


def _ensure_fork_server() -> None:
    """Start the fork server (if not running) with Ctrl-C ignored from its first instruction.

    A terminal's Ctrl-C reaches the whole process group. A fork server that received it while
    importing its preload would die with a KeyboardInterrupt traceback before
    `fuelsim.pipeline.worker_process` could ignore it; Python keeps an inherited SIG_IGN instead
    of installing its KeyboardInterrupt handler."""
    from multiprocessing import forkserver

    if threading.current_thread() is not threading.main_thread():
        forkserver.ensure_running()  # (signal handlers can only be changed in the main thread)
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        forkserver.ensure_running()
    finally:
        signal.signal(signal.SIGINT, previous)
