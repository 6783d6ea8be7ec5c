"""The RTDE server (port 30004): one session per client connection, each in its own thread.

A session answers the client's control packages (`rtde_protocol`), keeps its output and input
recipes, streams its output recipes at their frequencies once started (on the controller's
500 Hz ticks), and applies its input packages to the controller. What it refuses, it refuses
as the controller does: an unknown variable comes back NOT_FOUND, an input another client
writes IN_USE, and a malformed or unknown package closes the connection (logged), never
crashing or hanging the emulator.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import socket
import struct
import threading
import time
from collections.abc import Callable

from ecd_robot.emulator import rtde_protocol as rtde
from ecd_robot.emulator.controller import EmulatedController
from ecd_robot.emulator.rtde_protocol import ProtocolError, Recipe

log = logging.getLogger(__name__)

# What 'v' answers: an e-Series controller of a version that ur_rtde 1.6.5 treats as current
# (500 Hz; its 13-field control recipe and 58-field receive recipe, which change at 5.23).
CONTROLLER_VERSION = (5, 11, 1, 108318)


def recv_exact(sock: socket.socket, n: int) -> bytes:
    """Exactly n bytes, or ConnectionError when the peer closes first."""
    chunks, got = [], 0
    while got < n:
        chunk = sock.recv(n - got)
        if not chunk:
            raise ConnectionError("the client closed the connection")
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


def read_package(sock: socket.socket) -> tuple[int, bytes]:
    size, kind = rtde.HEADER.unpack(recv_exact(sock, rtde.HEADER.size))
    if size < rtde.HEADER.size or size > rtde.MAX_PACKAGE:
        raise ProtocolError(f"package size {size} is outside 3..{rtde.MAX_PACKAGE}")
    return kind, recv_exact(sock, size - rtde.HEADER.size)


class InputOwnership:
    """Which session writes which input field: a field is written by one client at a time."""

    def __init__(self) -> None:
        self._owner: dict[str, object] = {}
        self._lock = threading.Lock()

    def claim(self, session: object, names: tuple[str, ...]) -> list[bool]:
        """Claim every free name (all or none: a recipe with an IN_USE field claims nothing);
        returns which were free."""
        with self._lock:
            free = [self._owner.get(n, session) is session for n in names]
            if all(free):
                for n in names:
                    self._owner[n] = session
            return free

    def release(self, session: object) -> None:
        with self._lock:
            for name in [n for n, s in self._owner.items() if s is session]:
                del self._owner[name]


class RtdeSession:
    """One client's RTDE conversation."""

    def __init__(
        self,
        sock: socket.socket,
        controller: EmulatedController,
        inputs: InputOwnership,
        version: tuple[int, int, int, int] = CONTROLLER_VERSION,
        faults: SessionFaults | None = None,
    ) -> None:
        self.sock = sock
        self.controller = controller
        self.inputs = inputs
        self.version = version
        self.faults = faults or SessionFaults()
        self.protocol = 1  # until the client asks for 2
        self.outputs: dict[int, Recipe] = {}
        self.input_recipes: dict[int, Recipe] = {}
        self.started = False
        # Output and input recipes are numbered apart, each from 1 in the order they are set
        # up: ur_rtde hard-codes its input recipes' ids as 1, 2, 3, ...
        self._next_output_id = 1
        self._next_input_id = 1
        self._send_lock = threading.Lock()
        self._closed = threading.Event()
        self._streamer: threading.Thread | None = None
        self._outgoing: queue.Queue[tuple[float, bytes]] = queue.Queue(maxsize=1000)

    # ----------------------------------------------------------------- the conversation
    def serve(self) -> None:
        try:
            while not self._closed.is_set():
                kind, payload = read_package(self.sock)
                self._handle(kind, payload)
        except (ConnectionError, OSError):
            pass  # the client went away
        except ProtocolError as exc:
            log.warning("RTDE client refused, connection closed: %s", exc)
            self.controller.log.append(f"RTDE: closed a connection: {exc}")
        finally:
            self.close()

    def _handle(self, kind: int, payload: bytes) -> None:
        if kind == rtde.REQUEST_PROTOCOL_VERSION:
            if len(payload) != 2:
                raise ProtocolError("protocol version request without its uint16")
            (version,) = struct.unpack(">H", payload)
            accepted = version in (1, 2)
            if accepted:
                self.protocol = version
            self._send(rtde.package(kind, bytes([accepted])))
        elif kind == rtde.GET_URCONTROL_VERSION:
            self._send(rtde.package(kind, struct.pack(">IIII", *self.version)))
        elif kind == rtde.SETUP_OUTPUTS:
            self._setup_outputs(payload)
        elif kind == rtde.SETUP_INPUTS:
            self._setup_inputs(payload)
        elif kind == rtde.START:
            ok = bool(self.outputs or self.input_recipes)
            self._send(rtde.package(kind, bytes([ok])))
            if ok:
                self._start_streaming()
        elif kind == rtde.PAUSE:
            self.started = False
            self._send(rtde.package(kind, bytes([1])))
        elif kind == rtde.DATA_PACKAGE:
            self._input_package(payload)
        elif kind == rtde.TEXT_MESSAGE:
            pass  # a client's log line: nothing to answer
        else:
            raise ProtocolError(f"unknown package type {kind}")

    def _new_output_id(self) -> int:
        if self._next_output_id > 255:
            raise ProtocolError("more than 255 output recipes in one session")
        self._next_output_id += 1
        return self._next_output_id - 1

    def _new_input_id(self) -> int:
        if self._next_input_id > 255:
            raise ProtocolError("more than 255 input recipes in one session")
        self._next_input_id += 1
        return self._next_input_id - 1

    @property
    def role(self) -> str:
        """Which ur_rtde interface this client looks like, for faults aimed at one: "control"
        (writes the command register), "io" (inputs only), else "receive"."""
        # Snapshots: the session's thread may add recipes while the controller's asks.
        inputs = {n for r in list(self.input_recipes.values()) for n in r.names}
        if "input_int_register_0" in inputs:
            return "control"
        return "io" if inputs and not list(self.outputs) else "receive"

    def _setup_outputs(self, payload: bytes) -> None:
        frequency = 125.0
        if self.protocol >= 2:
            if len(payload) < 8:
                raise ProtocolError("output setup without its frequency")
            (frequency,) = struct.unpack(">d", payload[:8])
            payload = payload[8:]
        names = rtde.split_names(payload)
        types = tuple(rtde.OUTPUT_TYPES.get(n, rtde.NOT_FOUND) for n in names)
        usable = names and 0 < frequency <= rtde.MAX_FREQUENCY_HZ
        recipe_id = self._new_output_id() if usable and rtde.NOT_FOUND not in types else 0
        if recipe_id:
            self.outputs[recipe_id] = Recipe(recipe_id, names, types, frequency)
        self._send(rtde.package(rtde.SETUP_OUTPUTS, bytes([recipe_id]) + ",".join(types).encode()))

    def _setup_inputs(self, payload: bytes) -> None:
        names = rtde.split_names(payload)
        types = [rtde.INPUT_TYPES.get(n, rtde.NOT_FOUND) for n in names]
        free = self.inputs.claim(self, names) if rtde.NOT_FOUND not in types else []
        if free and not all(free):
            types = [t if ok else rtde.IN_USE for t, ok in zip(types, free, strict=True)]
        recipe_id = (
            self._new_input_id() if names and all(t in rtde.TYPE_FORMATS for t in types) else 0
        )
        if recipe_id:
            self.input_recipes[recipe_id] = Recipe(recipe_id, names, tuple(types))
        self._send(rtde.package(rtde.SETUP_INPUTS, bytes([recipe_id]) + ",".join(types).encode()))

    def _input_package(self, payload: bytes) -> None:
        if not payload:
            raise ProtocolError("data package without a recipe id")
        recipe = self.input_recipes.get(payload[0])
        if recipe is None:
            raise ProtocolError(f"data package for unknown input recipe {payload[0]}")
        # Applied whether or not the session has started: ur_rtde's IO interface never sends
        # a start, and its writes take effect on the controller.
        self.controller.apply_inputs(recipe.unpack(payload))

    # ----------------------------------------------------------------- streaming
    def _start_streaming(self) -> None:
        self.started = True
        if self._streamer is None and self.outputs:
            self.controller.subscribe(self.on_tick)
            self._streamer = threading.Thread(target=self._stream, daemon=True, name="rtde-out")
            self._streamer.start()

    def on_tick(self, cycle: int, outputs: dict[str, object]) -> None:
        """Called by the controller after every period: queue the recipes due now, packed
        with this period's values (so the stream keeps its frequency even when this session's
        sender thread is late)."""
        if not self.started or self.faults.stalled(self.role):
            return
        for recipe in list(self.outputs.values()):
            every = max(1, round(rtde.MAX_FREQUENCY_HZ / recipe.frequency))
            if cycle % every == 0:
                # A client that stopped reading: its packages are dropped.
                with contextlib.suppress(queue.Full):
                    self._outgoing.put_nowait((time.monotonic(), recipe.pack(outputs)))

    def _stream(self) -> None:
        try:
            while not self._closed.is_set():
                try:
                    queued_at, data = self._outgoing.get(timeout=0.5)
                except queue.Empty:
                    continue
                # A delay is latency: each package leaves `delay` after it was due, the stream
                # keeping its rate (as on a congested network), not a slower stream.
                wait = queued_at + self.faults.delay_s(self.role) - time.monotonic()
                if wait > 0:
                    self._closed.wait(wait)
                self._send(data)
        except OSError:
            self.close()

    def _send(self, data: bytes) -> None:
        with self._send_lock:
            self.sock.sendall(data)

    def close(self) -> None:
        if self._closed.is_set():
            return
        self._closed.set()
        self.started = False
        self.controller.unsubscribe(self.on_tick)
        self.inputs.release(self)
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)
        self.sock.close()


class SessionFaults:
    """Faults on the RTDE wire, switched while the emulator runs, each aimed at the sessions of
    one role (`RtdeSession.role`) or at all of them ("all")."""

    def __init__(self) -> None:
        self.stall: set[str] = set()  # roles whose state stream stops, the socket left open
        self.delay: dict[str, float] = {}  # role -> s added before each package

    def stalled(self, role: str) -> bool:
        return role in self.stall or "all" in self.stall

    def delay_s(self, role: str) -> float:
        return self.delay.get(role, self.delay.get("all", 0.0))


class Listener:
    """Accepts connections on a local address, each served by `handler` in its own thread."""

    def __init__(
        self, host: str, port: int, handler: Callable[[socket.socket], None], name: str
    ) -> None:
        self.name = name
        self.server = socket.create_server((host, port))
        self.server.settimeout(0.2)
        self.port = self.server.getsockname()[1]
        self.handler = handler
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.connections: list[socket.socket] = []
        self._thread = threading.Thread(target=self._accept, daemon=True, name=f"{name}-accept")
        self._thread.start()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self.connections.append(conn)
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        try:
            self.handler(conn)
        finally:
            with self._lock:
                if conn in self.connections:
                    self.connections.remove(conn)

    def drop_connections(self) -> None:
        """Close every open connection (the cable pulled); the port stays open."""
        with self._lock:
            dropped, self.connections = self.connections, []
        for conn in dropped:
            with contextlib.suppress(OSError):
                conn.shutdown(socket.SHUT_RDWR)
            conn.close()

    def close(self) -> None:
        self._stop.set()
        self.server.close()
        self.drop_connections()
        self._thread.join(timeout=1.0)
