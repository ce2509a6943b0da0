"""The emulated cards in a process of their own, reachable from the loop and the supervisor alike.

On the real robot the cards do not die with the loop: whatever process opens them next (the
supervisor, after a SIGKILL of the loop) finds them as the loop left them. To rehearse that,
:func:`start_card_server` runs the :class:`~hw_bridge.emulator.CardEmulator` and its plant in a
process that serves register reads and writes over a Unix socket, and :class:`RemoteCards` is
its client: a :class:`~hw_bridge.ports.PortIO` with the emulator's clock and ``advance``, which
:class:`~hw_bridge.backends.EmulatedBackend` drives exactly as the emulator itself. Writes are
sent in batches with the next request that needs an answer (a read, an advance), in order.

The server ignores the terminal's signals (it is in a session of its own), writes its journal
and final state (JSON: DAC codes and outputs, the plant's slider positions and velocities,
the start-up transients) when told to shut down, and exits by itself after ``idle_timeout``
seconds without a request.
"""

from __future__ import annotations

import csv
import json
import os
import secrets
import signal
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from multiprocessing.connection import Client, Connection, Listener
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hw_bridge.ports import JournalEntry, check_port, check_value
from hw_bridge.processes import helper_context
from prs3_env.robot.params import RobotParams


@dataclass(frozen=True)
class EmulatorSpec:
    """How to build the emulated robot in the server: the robot file (TOML text), the pose
    it starts at (z [m], roll, pitch [rad]) and :class:`~hw_bridge.emulator.CardEmulator`'s
    keyword arguments."""

    robot_toml: str
    pose: tuple[float, float, float]
    options: dict[str, Any] = field(default_factory=dict)

    def build(self):  # noqa: ANN201 - the emulator (imports MuJoCo: the server's process only)
        from hw_bridge.emulator import CardEmulator
        from prs3_env.sim.plant import Plant

        plant = Plant(RobotParams.from_toml_string(self.robot_toml, origin="card server",
                                                   check_ranges=False))
        plant.reset(self.pose)
        return CardEmulator(plant, **self.options)


def write_atomically(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (a partial file, then a rename): a
    process that waits for the file to appear never reads half of it."""
    target = Path(path)
    partial = target.with_name(target.name + ".partial")
    partial.write_text(text)
    partial.replace(target)


@dataclass(frozen=True)
class ServerAddress:
    """Where a card server listens, and the key its clients need."""

    path: str
    authkey: bytes
    pci_base: int
    pcl_base: int


def _state(emulator) -> dict[str, Any]:  # noqa: ANN001
    return {"time_s": emulator.clock(), "dac_codes": emulator.dac_codes.tolist(),
            "output_volts": emulator.output_volts.tolist(), "q": emulator.plant.q.tolist(),
            "qd": emulator.plant.qd.tolist(),
            "unsafe_events": [vars(e) for e in emulator.unsafe_events]}


def _write_journal(journal: list[JournalEntry], path: str) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(("time_s", "card", "offset", "value"))
        for t, card, offset, value in journal:
            w.writerow((repr(float(t)), card, int(offset), int(value)))


def _serve(spec: EmulatorSpec, address: ServerAddress, journal_path: str | None,
           state_path: str | None, idle_timeout: float, ready: Connection,
           realtime: tuple[int, int] | None) -> None:
    os.setsid()  # the terminal's Ctrl-C and hang-up are for the loop, not for the cards
    for sig in (signal.SIGINT, signal.SIGHUP, signal.SIGQUIT):
        signal.signal(sig, signal.SIG_IGN)
    if realtime is not None:  # a paced rehearsal: the cards answer like hardware would
        from hw_bridge.realtime import realtime_setup

        realtime_setup(priority=realtime[0], cpu=realtime[1])
    emulator = spec.build()
    lock = threading.Lock()
    stop = threading.Event()
    last = [time.monotonic()]
    listener = Listener(address.path, family="AF_UNIX", authkey=address.authkey)

    def handle(conn: Connection) -> None:
        with conn:
            while not stop.is_set():
                try:
                    writes, op = conn.recv()
                except (EOFError, OSError):
                    return
                with lock:
                    last[0] = time.monotonic()
                    try:
                        for port, value in writes:
                            emulator.write8(port, value)
                        kind = op[0]
                        if kind == "read":
                            reply: Any = emulator.read8(op[1])
                        elif kind == "read_many":
                            reply = emulator.read_many(op[1])
                        elif kind == "advance":
                            emulator.advance(op[1])
                            reply = None
                        elif kind == "clock":
                            reply = emulator.clock()
                        elif kind == "dac_delay":
                            reply = emulator.dac_delay
                        elif kind == "state":
                            reply = _state(emulator)
                        elif kind == "journal":
                            reply = list(emulator.journal)
                        elif kind == "call":  # a fault or a setting of the emulator
                            reply = getattr(emulator, op[1])(*op[2])
                        elif kind == "shutdown":
                            stop.set()
                            reply = None
                        else:
                            reply = ValueError(f"unknown card-server request {kind!r}")
                    except Exception as exc:  # the client gets the error, the server goes on
                        reply = exc
                    now = emulator.clock()
                try:
                    conn.send((reply, now))  # every answer carries the emulator's clock
                except (OSError, BrokenPipeError):
                    return

    def accept() -> None:
        while not stop.is_set():
            try:
                conn = listener.accept()
            except (OSError, EOFError):
                if stop.is_set():
                    return
                continue
            threading.Thread(target=handle, args=(conn,), daemon=True).start()

    threading.Thread(target=accept, daemon=True).start()
    ready.send("ready")
    ready.close()
    while not stop.wait(0.2):
        if time.monotonic() - last[0] > idle_timeout:
            stop.set()
    with lock:
        try:
            if journal_path:
                _write_journal(emulator.journal, journal_path)
            if state_path:
                write_atomically(state_path, json.dumps(_state(emulator), indent=1) + "\n")
        except OSError as exc:
            print(f"prs3 card server: its journal or final state could not be written "
                  f"({exc})", file=sys.stderr, flush=True)
    listener.close()


def start_card_server(spec: EmulatorSpec, journal_path: str | None = None,
                      state_path: str | None = None, idle_timeout: float = 120.0,
                      realtime: tuple[int, int] | None = None) -> tuple[Any, ServerAddress]:
    """Start a card server; returns its process and address once it listens. ``realtime``:
    (SCHED_FIFO priority, CPU) for a paced rehearsal."""
    folder = tempfile.mkdtemp(prefix="prs3-cards-")
    pci_base = int(spec.options.get("pci_base", 0xE000))
    pcl_base = int(spec.options.get("pcl_base", 0x300))
    address = ServerAddress(os.path.join(folder, "cards.sock"), secrets.token_bytes(16),
                            pci_base, pcl_base)
    ctx = helper_context()
    ready_r, ready_w = ctx.Pipe(duplex=False)
    process = ctx.Process(target=_serve, name="prs3-cards",
                          args=(spec, address, journal_path, state_path, idle_timeout, ready_w,
                                realtime))
    process.start()
    ready_w.close()
    if not ready_r.poll(120.0):
        process.kill()
        raise RuntimeError("the card server did not start within 120 s")
    ready_r.recv()
    ready_r.close()
    return process, address


class RemoteCards:
    """A client of a card server: the emulator's port, clock and ``advance`` in another process."""

    def __init__(self, address: ServerAddress) -> None:
        self.address = address
        self.pci_base, self.pcl_base = address.pci_base, address.pcl_base
        self._conn = Client(address.path, family="AF_UNIX", authkey=address.authkey)
        self._writes: list[tuple[int, int]] = []
        self._dac_delay: float | None = None
        self._clock: float | None = None
        self._drives = False  # this client has advanced the plant: the clock it saw stands

    def _ask(self, *op: Any) -> Any:
        writes, self._writes = self._writes, []
        self._conn.send((writes, op))
        reply, self._clock = self._conn.recv()
        if isinstance(reply, Exception):
            raise reply
        return reply

    # PortIO
    def read8(self, port: int) -> int:
        return int(self._ask("read", check_port(port)))

    def read_many(self, ports: list[int]) -> list[int]:
        """Reads of ``ports`` in that order, in one request."""
        return [int(v) for v in self._ask("read_many", [check_port(p) for p in ports])]

    def write8(self, port: int, value: int) -> None:
        self._writes.append((check_port(port), check_value(value)))

    def flush(self) -> None:
        """Send the writes not sent yet (they go with the next request otherwise)."""
        if self._writes:
            self._ask("clock")

    def close(self) -> None:
        self.flush()
        self._conn.close()

    # the emulator's time
    def clock(self) -> float:
        """The emulator's simulated time [s]. Only an ``advance`` moves it, and one process at
        a time drives the plant (the loop, or the supervisor after it): once this client has
        advanced it, the clock every answer carries is the time until its next advance, and
        the loop's cycle needs no request of its own for it; a client that has not (the
        supervisor while it watches) asks."""
        if not self._drives:
            self._ask("clock")
        assert self._clock is not None
        return self._clock

    def advance(self, dt: float | None = None) -> None:
        self._ask("advance", dt)
        self._drives = True

    @property
    def dac_delay(self) -> float:
        """The emulator's DAC write delay into each period in simulated time [s] (a setting:
        asked once)."""
        if self._dac_delay is None:
            self._dac_delay = float(self._ask("dac_delay"))
        return self._dac_delay

    def set_write_time(self, offset: float) -> None:
        """When within the period the next writes happen [s] (see the emulator's)."""
        self._ask("call", "set_write_time", (float(offset),))

    # inspection, faults, the end
    def state(self) -> dict[str, Any]:
        return self._ask("state")

    @property
    def journal(self) -> list[JournalEntry]:
        return [JournalEntry(*e) for e in self._ask("journal")]

    @property
    def dac_codes(self) -> NDArray[np.int64]:
        return np.array(self.state()["dac_codes"], dtype=np.int64)

    def call(self, method: str, *args: Any) -> Any:
        """Call one of the emulator's methods (a fault such as ``freeze_encoder``)."""
        return self._ask("call", method, args)

    def shutdown(self, timeout: float = 30.0) -> bool:
        """Tell the server to write its journal and state, and exit; False when it did not
        answer within ``timeout`` [s] (or is gone)."""
        writes, self._writes = self._writes, []
        try:
            self._conn.send((writes, ("shutdown",)))
            answered = self._conn.poll(timeout)
            if answered:
                self._conn.recv()
        except (EOFError, OSError):
            answered = False
        self._conn.close()
        return answered


def stop_card_server(process: Any, address: ServerAddress, timeout: float = 30.0) -> str:
    """End a card server: asked to write its journal and state and exit, then, after
    ``timeout`` [s], terminated and killed. Returns "" or what went wrong (never raises)."""
    problem = ""
    try:
        if process.is_alive() and not RemoteCards(address).shutdown(timeout):
            problem = f"the card server did not answer its shutdown within {timeout:.0f} s"
    except (OSError, EOFError) as exc:
        problem = f"the card server could not be reached to shut it down ({exc})"
    process.join(timeout)
    if process.is_alive():
        process.terminate()
        process.join(2.0)
    if process.is_alive():
        process.kill()
        process.join(5.0)
        problem = problem or f"the card server did not exit within {timeout:.0f} s: killed"
    return problem
