"""Scheduler addresses (issue 25): bad ones are one-line errors before any connection, and
every wait (connect, handshake, first worker) is bounded by CONNECT_TIMEOUT_S."""

from __future__ import annotations

import contextlib
import socket
import threading

import pytest

import smc_design
from smc_design.studies.cluster import check_address, connect

BAD = [
    ("", "expected an address"),
    ("://host:8786", "give the scheme"),
    ("tcp://host:port", "the port must be a number"),
    ("inproc://x", "not inproc://"),
    ("unix:///tmp/dask.sock", "not unix://"),
    ("ucx://host:8786", "not ucx://"),
    ("tcp://host:8786\nrm", "no spaces or control characters"),
    ("tcp://host:0", "the port must be a number in 1..65535"),
    ("tcp://host:99999", "the port must be a number in 1..65535"),
    ("gopher://host:70", "not gopher://"),
    ("tcp://host", "expected tcp://host:port"),
]


@pytest.mark.parametrize(("address", "words"), BAD)
def test_a_bad_address_is_refused_before_connecting(address, words):
    with pytest.raises(smc_design.DesignError) as caught:
        check_address(address)
    assert caught.value.field == "scheduler" and words in caught.value.reason
    assert "\n" not in str(caught.value).replace(repr(address), "")


def _refusal(address: str) -> smc_design.DesignError:
    """The refusal of ``connect(address)`` (2 s per wait)."""
    with pytest.raises(smc_design.DesignError) as caught, connect(address, timeout=2.0):
        pass
    return caught.value


def test_a_closed_port_is_one_line():
    with socket.socket() as probe:  # a port nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    assert _refusal(f"tcp://127.0.0.1:{port}").reason.startswith(
        "cannot reach a Dask scheduler at tcp://127"
    )


def _server(reply: bytes | None) -> tuple[socket.socket, int]:
    """A TCP server that accepts and then says ``reply`` (or nothing) and holds the line."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(4)
    held: list[socket.socket] = []

    def serve() -> None:
        while True:
            try:
                connection, _ = server.accept()
            except OSError:
                return
            held.append(connection)
            if reply is not None:
                with contextlib.suppress(OSError):
                    connection.sendall(reply)

    threading.Thread(target=serve, daemon=True).start()
    return server, server.getsockname()[1]


@pytest.mark.slow
@pytest.mark.parametrize(
    "reply",
    [None, b"HTTP/1.1 200 OK\r\nContent-Length: 2\r\n\r\nok", b"\xff" * 64],
    ids=["silent", "http", "garbage"],
)
def test_a_server_that_is_no_scheduler_is_abandoned(reply):
    """The handshake never completes: the run is refused at the deadline (115 s before)."""
    pytest.importorskip("distributed")
    server, port = _server(reply)
    try:
        refusal = _refusal(f"tcp://127.0.0.1:{port}")
        assert refusal.field == "scheduler"
        assert f"cannot reach a Dask scheduler at tcp://127.0.0.1:{port}" in refusal.reason
    finally:
        server.close()


@pytest.mark.slow
def test_a_scheduler_without_workers_is_named():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=0, processes=False, protocol="tcp://", dashboard_address=None, scheduler_port=0
    ) as cluster:
        assert "has no worker" in _refusal(cluster.scheduler_address).reason
