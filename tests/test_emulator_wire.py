"""The UR controller emulator on the wire, spoken to byte by byte: RTDE's handshake, recipes,
streaming and inputs as UR's RTDE guide defines them, the dashboard's replies, and malformed or
out-of-order messages answered as the controller answers them (refused or the connection
closed), never a crash or a hang of the emulator."""

import itertools
import socket
import struct
import time

import pytest
from conftest import wait_for

from ecd_robot.emulator import rtde_protocol as rtde
from ecd_robot.emulator.rtde_server import read_package
from ecd_robot.emulator.server import STANDARD_PORTS, UREmulator, free_loopback_host


@pytest.fixture
def emulator():
    with UREmulator(free_loopback_host()) as emu:
        yield emu


def connect(emu, port=STANDARD_PORTS.rtde) -> socket.socket:
    sock = socket.create_connection((emu.host, port), timeout=2.0)
    return sock


def ask(sock, kind: int, payload: bytes = b"") -> tuple[int, bytes]:
    sock.sendall(rtde.package(kind, payload))
    return read_package(sock)


def handshake(sock) -> None:
    assert ask(sock, rtde.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2)) == (ord("V"), b"\x01")


def setup_outputs(sock, names: str, hz: float = 100.0) -> tuple[int, list[str]]:
    kind, payload = ask(sock, rtde.SETUP_OUTPUTS, struct.pack(">d", hz) + names.encode())
    assert kind == rtde.SETUP_OUTPUTS
    return payload[0], payload[1:].decode().split(",")


def closed(sock) -> bool:
    """The emulator closed the connection (within 2 s)."""
    try:
        return sock.recv(1) == b""
    except ConnectionResetError:
        return True


def test_the_handshake_recipes_and_the_stream(emulator):
    with connect(emulator) as sock:
        assert ask(sock, rtde.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 9)) == (86, b"\x00")
        handshake(sock)
        kind, payload = ask(sock, rtde.GET_URCONTROL_VERSION)
        assert kind == ord("v") and struct.unpack(">IIII", payload)[0] == 5
        recipe, types = setup_outputs(sock, "timestamp,actual_q,robot_mode,safety_status_bits")
        assert recipe == 1 and types == ["DOUBLE", "VECTOR6D", "INT32", "UINT32"]
        unknown, types = setup_outputs(sock, "actual_q,no_such_variable")
        assert unknown == 0 and types == ["VECTOR6D", "NOT_FOUND"]  # an invalid recipe
        assert ask(sock, rtde.START) == (ord("S"), b"\x01")
        layout = struct.Struct(">Bd6diI")
        stamps = []
        started = time.monotonic()
        while time.monotonic() - started < 0.3:
            kind, payload = read_package(sock)
            assert kind == ord("U") and payload[0] == 1
            stamp, *_q, mode, bits = layout.unpack(payload)[1:]
            stamps.append(stamp)
        assert mode == 7 and bits & 1  # RUNNING, normal safety
        # 100 Hz asked: packages every 10 ms of controller time.
        steps = {round(b - a, 4) for a, b in itertools.pairwise(stamps)}
        assert steps == {0.01}
        assert ask(sock, rtde.PAUSE)[0] == ord("P")


def test_inputs_reach_the_registers_and_are_owned_by_one_client(emulator):
    names = b"input_int_register_24,input_double_register_24"
    with connect(emulator) as a, connect(emulator) as b:
        handshake(a)
        handshake(b)
        _kind, payload = ask(a, rtde.SETUP_INPUTS, names)
        assert payload[0] == 1 and payload[1:] == b"INT32,DOUBLE"
        _kind, payload = ask(b, rtde.SETUP_INPUTS, names)
        assert payload[0] == 0 and payload[1:] == b"IN_USE,IN_USE"
        assert ask(a, rtde.START)[1] == b"\x01"
        a.sendall(rtde.package(rtde.DATA_PACKAGE, struct.pack(">Bid", 1, 42, 2.5)))
        deadline = time.monotonic() + 2
        while emulator.controller.registers.input_int[24] != 42:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        assert emulator.controller.registers.input_double[24] == 2.5

    # Once the writer is gone, its fields are free again (when its session has seen the close:
    # asked again until then, within a bound).
    def fields_free() -> bool:
        with connect(emulator) as c:
            handshake(c)
            return ask(c, rtde.SETUP_INPUTS, names)[1][0] == 1

    wait_for(fields_free, timeout=5.0)


@pytest.mark.parametrize(
    "garbage",
    [
        rtde.HEADER.pack(2, ord("V")),  # a size smaller than the header
        rtde.HEADER.pack(60000, ord("O")) + b"x" * 10,  # larger than any RTDE package
        rtde.package(ord("X"), b"hello"),  # an unknown package type
        rtde.package(rtde.DATA_PACKAGE, b"\x07\x00"),  # data for a recipe never set up
        rtde.package(rtde.REQUEST_PROTOCOL_VERSION, b"\x02"),  # a version without its uint16
        rtde.package(rtde.SETUP_OUTPUTS, b"\x00\x01"),  # v2 setup without its frequency
    ],
)
def test_malformed_packages_close_the_connection_and_the_emulator_serves_on(emulator, garbage):
    with connect(emulator) as sock:
        handshake(sock)
        sock.sendall(garbage)
        assert closed(sock)
    assert emulator.controller.log and "RTDE: closed a connection" in emulator.controller.log[-1]
    with connect(emulator) as again:  # nothing hangs: the next client is served
        handshake(again)


def test_a_truncated_input_package_closes_the_connection(emulator):
    with connect(emulator) as sock:
        handshake(sock)
        ask(sock, rtde.SETUP_INPUTS, b"input_int_register_30")
        ask(sock, rtde.START)
        sock.sendall(rtde.package(rtde.DATA_PACKAGE, b"\x01\x00\x00"))  # 2 of its 4 bytes
        assert closed(sock)


def dashboard_lines(emulator, *commands: str) -> list[str]:
    with connect(emulator, STANDARD_PORTS.dashboard) as sock:
        f = sock.makefile("rw")
        lines = [f.readline().strip()]
        for command in commands:
            f.write(command + "\n")
            f.flush()
            lines.append(f.readline().strip())
        return lines


def test_the_dashboard_answers_in_the_controllers_words(emulator):
    lines = dashboard_lines(
        emulator, "robotmode", "safetystatus", "programState", "play", "stop", "dance",
        "load missing.urp", "is in remote control",
    )  # fmt: skip
    assert lines == [
        "Connected: Universal Robots Dashboard Server",
        "Robotmode: RUNNING",
        "Safetystatus: NORMAL",
        "STOPPED <unnamed>",
        "Failed to execute: play",
        "Failed to execute: stop",
        "could not understand: 'dance'",
        "File not found: missing.urp",
        "true",
    ]


def test_a_protective_stop_is_unlocked_only_after_five_seconds(emulator):
    emulator.handle_command("protective_stop")
    c = emulator.controller
    assert dashboard_lines(emulator, "safetystatus")[1] == "Safetystatus: PROTECTIVE_STOP"
    reply = dashboard_lines(emulator, "unlock protective stop")[1]
    assert reply.startswith("Cannot unlock protective stop until 5s after occurrence")
    with c.lock:
        c.stopped_at -= 5.0  # as if five seconds had passed
    assert dashboard_lines(emulator, "unlock protective stop")[1] == "Protective stop releasing"
    assert c.safety_mode == 1 and not c.arm.protective_stop


def test_a_script_it_does_not_model_is_refused_not_run(emulator):
    with connect(emulator, STANDARD_PORTS.secondary) as sock:
        sock.sendall(b"def my_program():\n  movej([0,0,0,0,0,0])\nend\n")
    deadline = time.monotonic() + 2
    while not any("script refused" in line for line in emulator.controller.log):
        assert time.monotonic() < deadline
        time.sleep(0.02)
    assert emulator.controller.program is None
