"""Running tasks on a Dask distributed cluster (the optional extra ``.[cluster]``).

`connect` reaches a scheduler within a few seconds or names the address it could not reach;
`each_completed` submits one task per chunk and yields each chunk's result once, in the order
they finish. A worker that dies takes its running tasks with it; the scheduler gives them to
another worker (Dask's ``distributed.scheduler.allowed-failures``), and a chunk's result is
only taken from the task that finished it, so no sample is lost or counted twice.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import uuid
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from ..core.errors import DesignError, ToolchainError

__all__ = ["CONNECT_TIMEOUT_S", "SCHEMES", "check_address", "connect", "each_completed"]

CONNECT_TIMEOUT_S = 5.0


def _distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise ToolchainError(
            "running on a Dask cluster needs the optional extra: pip install 'smc-design[cluster]'"
        ) from None
    return distributed


SCHEMES = ("tcp", "tls")
"""The transports a study connects over (Dask's inproc, unix and ucx are refused by name)."""


def check_address(address: object) -> tuple[str, str, int]:
    """``address`` as (scheme, host, port), refused in one line naming ``scheduler`` unless it
    is ``tcp://host:port``, ``tls://host:port`` or ``host:port`` with a port in 1..65535.

    Examples
    --------
    >>> check_address("tcp://10.0.0.9:8786"), check_address("localhost:8786")
    (('tcp', '10.0.0.9', 8786), ('tcp', 'localhost', 8786))
    >>> check_address("inproc://x")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    smc_design.DesignError: scheduler: 'inproc://x' is not a scheduler address: ... not inproc://
    """
    if not isinstance(address, str) or not address:
        raise DesignError("scheduler", "expected an address such as tcp://host:8786")
    shown = repr(address) if len(address) <= 80 else repr(address[:80] + "...")

    def refuse(why: str) -> DesignError:
        return DesignError("scheduler", f"{shown} is not a scheduler address: {why}")

    if any(not c.isprintable() or c.isspace() for c in address):
        raise refuse("an address holds no spaces or control characters")
    scheme, separator, rest = address.rpartition("://")
    if not separator:
        scheme, rest = "tcp", address
    if scheme not in SCHEMES:
        wrong = f"not {scheme}://" if scheme else "give the scheme"
        raise refuse(f"a study connects over tcp:// or tls://, {wrong}")
    host, colon, port_text = rest.rpartition(":")
    if not colon or not host or "/" in rest:
        raise refuse(f"expected {scheme}://host:port (e.g. tcp://host:8786)")
    if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
        raise refuse("the port must be a number in 1..65535")
    return scheme, host.strip("[]"), int(port_text)


@contextlib.contextmanager
def connect(address: str, timeout: float = CONNECT_TIMEOUT_S) -> Iterator[Any]:
    """A client of the scheduler at ``address`` with at least one worker; a `DesignError`
    naming ``scheduler`` when the address is not one (`check_address`), or when the
    scheduler does not answer, or has no worker, within ``timeout`` seconds each (a silent
    server or one that speaks another protocol is abandoned at the deadline)."""
    _scheme, host, port = check_address(address)
    distributed = _distributed()
    try:  # a closed port or an unknown host, refused at once
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        raise DesignError(
            "scheduler",
            f"cannot reach a Dask scheduler at {address} within {timeout:g} s ({_reason(exc)})",
        ) from None
    client = _within(
        timeout + 1.0,
        lambda: distributed.Client(address, timeout=timeout, set_as_default=False),
        f"cannot reach a Dask scheduler at {address} within {timeout:g} s",
    )
    try:
        _within(
            timeout + 1.0,
            lambda: client.wait_for_workers(1, timeout=timeout),
            f"the Dask scheduler at {address} has no worker (waited {timeout:g} s)",
        )
        yield client
    finally:
        with contextlib.suppress(Exception):
            client.close(timeout=timeout)


def _reason(exc: BaseException) -> str:
    return (" ".join(str(exc).split()) or type(exc).__name__)[:160]


_KEPT: list[Any] = []
"""What a failed or given-up connection left (a client that connected after the deadline, an
exception whose traceback holds a half-built client), kept for the life of the process: a
Dask Client collected at an arbitrary moment closes its event loop from its __del__, and
when that moment falls inside another cluster's start in the same thread (LocalCluster after
a bad address, in one notebook) it waits for ever on the lock that start holds."""
_KEPT_LOCK = threading.Lock()


def _within(seconds: float, work: Callable[[], Any], failure: str) -> Any:
    """``work()`` on a helper thread, given up after ``seconds``: a Dask handshake with a
    server that never answers would otherwise hold the run for minutes."""
    outcome: list[Any] = []
    given_up: list[bool] = []
    done = threading.Event()

    def run() -> None:
        try:
            result = (True, work())
        except BaseException as exc:  # the client's own errors: timeouts, refused handshakes
            result = (False, exc)
        with _KEPT_LOCK:
            outcome.append(result)
            late = bool(given_up)
            if late or not result[0]:
                _KEPT.append(result)
        if late and result[0] and hasattr(result[1], "close"):
            with contextlib.suppress(Exception):  # closed here, not by a collection
                result[1].close()
        done.set()

    # a daemon thread: one stuck in a handshake must not hold the interpreter at its exit
    threading.Thread(target=run, name="smc-design-dask-connect", daemon=True).start()
    answered = done.wait(seconds)
    with _KEPT_LOCK:
        if not answered and not outcome:
            given_up.append(True)
    if not outcome:
        raise DesignError("scheduler", f"{failure} (no answer)")
    ok, value = outcome[0]
    if not ok:
        raise DesignError("scheduler", f"{failure} ({_reason(value)})") from None
    return value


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
            try:
                result = future.result()
            except distributed.KilledWorker as exc:  # every worker that ran it died
                raise ToolchainError(
                    "the Dask cluster lost the workers running a chunk (KilledWorker: the"
                    " scheduler gave up on it): start workers and run the study again",
                    _reason(exc),
                ) from None
            yield result
    finally:
        pending = [f for f in futures if not f.done()]
        if pending:
            client.cancel(pending)
