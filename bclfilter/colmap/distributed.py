"""Ray scale-out of the verification: batches of pairs as Ray tasks, one writer.

``run_batches(batches, opts, write, workers=N)`` starts (or joins, ``address=...``) Ray, keeps
at most ``2 x workers`` batches in flight (``2 x`` the cluster's CPUs when joining), and hands
every finished batch to ``write`` in THIS process, the database's only writer, as it arrives.

* Each task is ``bclfilter.colmap.worker.verify_batch`` on one batch; a worker process keeps
  its ``BCLFilter`` between tasks (the model loads once per process, not per batch).
* A worker that dies (killed, out of memory) fails its task, and Ray runs the task again on
  another worker (``max_retries``); the writer keys every batch and pair by id, so a batch
  that arrives twice is dropped, not written twice, and none is lost: ``run_batches``
  returns only when every batch has been written or a task failed for good (raised).
* On a cluster every node needs bclfilter (and torch) installed: tasks import it by name.
"""

from __future__ import annotations

from typing import Callable, Iterator

from bclfilter.colmap._deps import require_ray
from bclfilter.colmap.worker import verify_batch

__all__ = ["run_batches", "MAX_RETRIES"]

#: How often Ray re-runs a batch whose worker died before it fails the run.
MAX_RETRIES = 3


def run_batches(batches: Iterator[tuple[int, list]], opts: dict,
                write: Callable[[int, list], None], *, workers: int = 0,
                address: str | None = None) -> None:
    """Verify ``(batch_index, payload)`` items on Ray workers; ``write(index, results)`` each.

    Args:
        batches: an iterator of ``(index, payload)`` (``bclfilter.colmap.worker``), consumed
            lazily as tasks finish, so the driver holds only the batches in flight.
        opts: ``bclfilter.colmap.worker.VerifyOptions``.
        write: called in this process, once per finished batch.
        workers: CPUs of the local Ray instance started when Ray is not running yet.
        address: a Ray cluster to join instead (``ray.init(address=...)``).
    """
    ray = require_ray()
    started = False
    if not ray.is_initialized():
        if address is not None:
            ray.init(address=address, logging_level="ERROR", log_to_driver=False)
        else:
            # each worker uses one CPU (opts["threads"] torch threads), the driver writes
            ray.init(num_cpus=int(workers), include_dashboard=False, logging_level="ERROR",
                     log_to_driver=False)
        started = True
    try:
        cpus = int(ray.cluster_resources().get("CPU", max(workers, 1)))
        window = 2 * max(1, workers if address is None else cpus)
        task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES)(verify_batch)
        in_flight: dict = {}
        source = iter(batches)
        exhausted = False
        while True:
            while not exhausted and len(in_flight) < window:
                try:
                    b, payload = next(source)
                except StopIteration:
                    exhausted = True
                    break
                in_flight[task.remote(payload, opts, b)] = b
            if not in_flight:
                break
            ready, _ = ray.wait(list(in_flight), num_returns=1)
            for ref in ready:
                b = in_flight.pop(ref)
                write(b, ray.get(ref))  # raises if the task failed after its retries
    finally:
        if started:
            ray.shutdown()
