"""The serial link to a controller running as a program: the host build of the
processor-in-the-loop firmware, or the firmware inside an emulator (QEMU, simavr), whose serial
port is the program's stdin and stdout.

Frames, little-endian (the firmware's `pil_main.c` holds the other side): ``A5 5A``, a type
byte, the payload length (2 bytes), the payload, and the CRC-16/CCITT-FALSE of type, length and
payload. A request is answered by one reply of the same type, or by ``E`` (the step the
firmware last saw, and why it refused the frame). Nothing is ever held silently: a reply that
fails its checksum, answers another step, or does not come is a `LinkError` naming the step.
"""

from __future__ import annotations

import contextlib
import os
import selectors
import signal
import struct
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from smc_design.core import ToolchainError, die_with_parent

__all__ = [
    "REFUSALS",
    "Hello",
    "Link",
    "LinkError",
    "StepReply",
    "crc16",
    "frame",
]

SYNC = b"\xa5\x5a"
REFUSALS = {1: "it failed its checksum", 2: "its length is wrong", 3: "its type is unknown"}
"""The firmware's reasons for refusing a request (``E`` frames)."""


class LinkError(ToolchainError):
    """The link to the controller failed: a frame lost or corrupted, a target that stopped
    answering or exited. The message names the step."""


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (polynomial 0x1021, start 0xFFFF), as the firmware computes it.

    Examples
    --------
    >>> hex(crc16(b"123456789"))
    '0x29b1'
    """
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def frame(kind: str, payload: bytes) -> bytes:
    """One frame of type ``kind`` (a letter) carrying ``payload``.

    Examples
    --------
    >>> frame("H", b"").hex()
    'a55a4800009078'
    """
    body = kind.encode("ascii") + struct.pack("<H", len(payload)) + payload
    return SYNC + body + struct.pack("<H", crc16(body))


@dataclass(frozen=True)
class Hello:
    """What the firmware says of itself: the size of its real type, its vector lengths, the
    protocol version and the timer ticks of an empty timed call (subtracted from each step)."""

    real_bytes: int
    n_x: int
    n_r: int
    n_u: int
    n_c: int
    version: int
    overhead_ticks: int


@dataclass(frozen=True)
class StepReply:
    """One step's answer: its code, command, state after the step, the timer ticks the call
    took (before the overhead is subtracted) and the stack it used (bytes; 0 when the port
    does not paint the stack)."""

    code: int
    command: np.ndarray
    state: np.ndarray
    ticks: int
    stack: int


class Link:
    """A running controller program and its serial stream.

    Parameters
    ----------
    command
        The program and its arguments (an emulator with the firmware).
    dtype
        The controller's real type on the wire (``<f4`` or ``<f8``).
    timeout
        Seconds a reply may take before the target counts as not answering.
    name
        What the messages call the target.
    """

    def __init__(
        self, command: Sequence[str], dtype: str, timeout: float, name: str = "target"
    ) -> None:
        self.dtype = np.dtype(dtype)
        self.timeout = timeout
        self.name = name
        self.corrupt_next = False  # a test's fault: flip a bit of the next request
        self.drop_next = False  # a test's fault: do not send the next request
        try:
            self.process = subprocess.Popen(
                list(command),
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                start_new_session=True,
                # an emulated board waiting on its serial port spins for ever: killed with
                # this process if it dies outright (interrupted, `Link.close` ends it)
                preexec_fn=die_with_parent(),
            )
        except OSError as exc:
            raise ToolchainError(f"{name}: cannot start {command[0]} ({exc})") from None
        self._selector = selectors.DefaultSelector()
        assert self.process.stdout is not None
        os.set_blocking(self.process.stdout.fileno(), False)
        self._selector.register(self.process.stdout, selectors.EVENT_READ)
        self._buffer = bytearray()

    # -- requests ---------------------------------------------------------------------------

    def hello(self) -> Hello:
        """Ask the firmware what it is."""
        payload = self._ask("H", b"", "the greeting")
        real, n_x, n_r, n_u, n_c, version, overhead = struct.unpack("<6BI", payload)
        return Hello(real, n_x, n_r, n_u, n_c, version, overhead)

    def start(self, reading: np.ndarray, n_c: int) -> np.ndarray:
        """Reset the controller's state from the first reading; the state."""
        payload = self._ask("I", self._reals(reading), "the start")
        return np.frombuffer(payload, dtype=self.dtype, count=n_c).astype(float)

    def step(
        self, k: int, dt: float, reading: np.ndarray, reference: np.ndarray, n_u: int, n_c: int
    ) -> StepReply:
        """Step ``k`` of the controller."""
        request = struct.pack("<I", k) + self._reals([dt, *reading, *reference])
        payload = self._ask("S", request, f"step {k}", k)
        answered, ticks, stack, code = struct.unpack("<IIHB", payload[:11])
        if answered != k:
            raise LinkError(f"{self.name}: step {k} was answered as step {answered}")
        reals = np.frombuffer(payload[12:], dtype=self.dtype)
        return StepReply(
            code=int(code),
            command=reals[:n_u].astype(float),
            state=reals[n_u : n_u + n_c].astype(float),
            ticks=int(ticks),
            stack=int(stack),
        )

    def close(self) -> None:
        """End the program (closing its input first, so a firmware's host build exits)."""
        try:
            if self.process.stdin is not None:
                self.process.stdin.close()
        except OSError:
            pass  # a target that already exited: its pipe is broken
        if self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.process.pid, signal.SIGKILL)
        self.process.wait()
        self._selector.close()
        for stream in (self.process.stdout, self.process.stderr):
            if stream is not None:
                stream.close()

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- frames -----------------------------------------------------------------------------

    def _reals(self, values: Sequence[float] | np.ndarray) -> bytes:
        return np.asarray(values, dtype=float).astype(self.dtype).tobytes()

    def _ask(self, kind: str, payload: bytes, what: str, k: int | None = None) -> bytes:
        data = frame(kind, payload)
        if self.corrupt_next:
            self.corrupt_next = False
            data = data[:-3] + bytes([data[-3] ^ 0x01]) + data[-2:]
        if self.drop_next:
            self.drop_next = False
        else:
            self._send(data, what)
        answer, body = self._receive(what)
        if answer == "E":
            last, reason = struct.unpack("<IB", body[:5])
            why = REFUSALS.get(reason, f"reason {reason}")
            raise LinkError(
                f"{self.name}: {what} was refused by the target ({why}; its last step {last})"
            )
        if answer != kind:
            raise LinkError(f"{self.name}: {what} was answered by a {answer!r} frame")
        return body

    def _send(self, data: bytes, what: str) -> None:
        try:
            assert self.process.stdin is not None
            self.process.stdin.write(data)
            self.process.stdin.flush()
        except (BrokenPipeError, OSError):
            raise self._gone(what) from None

    def _receive(self, what: str) -> tuple[str, bytes]:
        self._skip_to_sync(what)
        header = self._read(3, what)
        length = struct.unpack("<H", header[1:])[0]
        body = self._read(length, what)
        (check,) = struct.unpack("<H", self._read(2, what))
        if crc16(header + body) != check:
            raise LinkError(f"{self.name}: the reply to {what} failed its checksum")
        return chr(header[0]), body

    def _skip_to_sync(self, what: str) -> None:
        while True:
            self._fill(2, what)
            at = self._buffer.find(SYNC)
            if at >= 0:
                del self._buffer[: at + 2]
                return
            del self._buffer[:-1]  # keep a last A5, the sync may continue in the next read

    def _read(self, count: int, what: str) -> bytes:
        self._fill(count, what)
        out = bytes(self._buffer[:count])
        del self._buffer[:count]
        return out

    def _fill(self, count: int, what: str) -> None:
        stream = self.process.stdout
        assert stream is not None
        while len(self._buffer) < count:
            if not self._selector.select(self.timeout):
                raise LinkError(
                    f"{self.name}: no answer to {what} within {self.timeout:g} s (the target"
                    " stopped answering)"
                )
            chunk = stream.read(65536)
            if chunk == b"":
                raise self._gone(what)
            if chunk:
                self._buffer.extend(chunk)

    def _gone(self, what: str) -> LinkError:
        code = self.process.poll()
        if code is None:
            try:
                code = self.process.wait(timeout=self.timeout)
            except subprocess.TimeoutExpired:
                code = None
        said = b""
        if self.process.stderr is not None and code is not None:
            said = self.process.stderr.read() or b""
        tail = said.decode("utf-8", "replace").strip().splitlines()[-1:] or [""]
        end = f"exited with code {code}" if code is not None else "closed its output"
        return LinkError(f"{self.name} {end} at {what}" + (f": {tail[0]}" if tail[0] else ""))
