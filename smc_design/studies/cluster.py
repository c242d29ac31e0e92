"""Running tasks on a Dask distributed cluster (the optional extra ``.[cluster]``).

`connect` reaches a scheduler within a few seconds or names the address it could not reach;
`each_completed` submits one task per chunk and yields each chunk's result once, in the order
they finish. A worker that dies takes its running tasks with it; the scheduler gives them to
another worker (Dask's ``distributed.scheduler.allowed-failures``), and a chunk's result is
only taken from the task that finished it, so no sample is lost or counted twice.
"""

from __future__ import annotations

import contextlib
import uuid
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from ..core.errors import DesignError, ToolchainError

__all__ = ["CONNECT_TIMEOUT_S", "connect", "each_completed"]

CONNECT_TIMEOUT_S = 5.0


def _distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise ToolchainError(
            "running on a Dask cluster needs the optional extra: pip install 'smc-design[cluster]'"
        ) from None
    return distributed


@contextlib.contextmanager
def connect(address: str, timeout: float = CONNECT_TIMEOUT_S) -> Iterator[Any]:
    """A client of the scheduler at ``address``; a `DesignError` naming ``scheduler`` when it
    does not answer within ``timeout`` seconds."""
    distributed = _distributed()
    if "://" not in address and ":" not in address:
        raise DesignError(
            "scheduler", f"{address!r} is not a scheduler address (e.g. tcp://host:8786)"
        )
    try:
        client = distributed.Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise DesignError(
            "scheduler",
            f"cannot reach a Dask scheduler at {address} within {timeout:g} s ({reason[:160]})",
        ) from None
    try:
        yield client
    finally:
        client.close()


def each_completed(
    client: Any,
    function: Callable[..., Any],
    spec: Any,
    chunks: Sequence[Any],
    stop: list[bool],
) -> Iterator[Any]:
    """Submit ``function(spec, chunk, threads=1)`` for every chunk; yield results as they
    finish. When ``stop`` becomes true the tasks not yet finished are cancelled.

    Each task runs on one thread of its worker (a worker's threads run tasks side by side).
    """
    distributed = _distributed()
    shared = client.scatter(spec, broadcast=True)
    study = uuid.uuid4().hex[:12]  # keys unique per study: a cluster outlives studies
    futures = [
        client.submit(function, shared, chunk, threads=1, pure=False, key=f"smc-{study}-{i}")
        for i, chunk in enumerate(chunks)
    ]
    try:
        for future in distributed.as_completed(futures, loop=client.loop):
            if stop:
                break
            yield future.result()
    finally:
        pending = [f for f in futures if not f.done()]
        if pending:
            client.cancel(pending)
