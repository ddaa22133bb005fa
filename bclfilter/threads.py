"""How many torch threads the network's forward uses: ``network_threads``.

A forward at N = 2000 is hundreds of OpenMP parallel regions, each ending at a barrier. When
another process holds one of the cores, every barrier waits for the thread that process keeps
off its core, and a forward on 2 threads beside one busy loop took 3.6x its idle time (25x
beside a stream of small torch calls), where losing one of two cores explains 2x. So under
``threads="auto"`` the forward runs on no more threads than there are cores free at the
moment it starts, read from the kernel's count of runnable tasks (``/proc/loadavg``, tens of
microseconds) less this process's own; ``docs/speed.md`` has the measurements.

    with network_threads("auto"):   # min(torch.get_num_threads(), free cores), at least 1
        out = model(x)
    with network_threads(1):        # exactly 1, whatever the load
        ...

The upper bound is ``torch.get_num_threads()`` at call time, so a caller's own
``torch.set_num_threads(k)`` stays the most the forward uses; the previous count is restored
on exit. Where ``/proc`` is missing (macOS, Windows) ``"auto"`` keeps the caller's count.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

import torch

__all__ = ["THREAD_POLICIES", "free_cpus", "network_threads", "resolve_threads"]

#: The named thread policies (an integer >= 1 is the other choice).
THREAD_POLICIES = ("auto",)


def _usable_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def _own_running_threads() -> int:
    """This process's threads in state R (running or runnable), the calling one included."""
    count = 0
    for stat in Path("/proc/self/task").glob("*/stat"):
        try:
            text = stat.read_text()
        except OSError:  # the thread ended meanwhile
            continue
        # the state is the first field after the parenthesised command name
        if text[text.rfind(")") + 2:].startswith("R"):
            count += 1
    return max(count, 1)


def free_cpus() -> int | None:
    """Cores of this process's affinity set that no other process's runnable task holds now.

    Returns:
        An integer in ``[0, usable cores]``, or ``None`` where ``/proc/loadavg`` is missing.
    """
    try:
        running = int(Path("/proc/loadavg").read_text().split()[3].split("/")[0])
    except (OSError, IndexError, ValueError):
        return None
    others = max(0, running - _own_running_threads())
    return max(0, _usable_cpus() - others)


def resolve_threads(threads: int | str | None) -> int:
    """The thread count a forward starting now gets under ``threads`` (``"auto"``, an integer
    >= 1, or ``None``: torch's count as it is)."""
    if threads is None:
        return torch.get_num_threads()
    if threads == "auto":
        cap = torch.get_num_threads()
        free = free_cpus()
        return cap if free is None else max(1, min(cap, free))
    return int(threads)


@contextmanager
def network_threads(threads: int | str | None = "auto"):
    """Run the body with ``resolve_threads(threads)`` torch threads, then restore the count.

    Args:
        threads: ``"auto"`` (the caller's count, capped by the cores free now), an integer
            >= 1 (exactly that many), or ``None`` (leave torch's count alone).
    Yields:
        The thread count in force.
    """
    previous = torch.get_num_threads()
    n = resolve_threads(threads)
    if n != previous:
        torch.set_num_threads(n)
    try:
        yield n
    finally:
        if torch.get_num_threads() != previous:
            torch.set_num_threads(previous)
