"""The primary, secondary and real-time client interfaces (30001-30003): clients send URScript.

The emulator cannot interpret arbitrary URScript. It recognises the programs it models
(`control_script.recognise`: ur_rtde's RTDE control script, by its header) and runs their
model; any other program is refused as a controller refuses a program it cannot compile: it
does not run, the runtime state stays stopped, and the refusal is logged on the controller
(`controller.log`) and answered on the dashboard's `programState`.
"""

from __future__ import annotations

import socket
from collections.abc import Callable

from ecd_robot.emulator.controller import EmulatedController, Program

MAX_SCRIPT = 1 << 20  # bytes: a program larger than this is not a URScript client's


class ScriptPort:
    """Collects each connection's script text; a complete program is recognised and run."""

    def __init__(self, controller: EmulatedController) -> None:
        self.controller = controller
        self.received: list[str] = []
        # Programs stored on the controller, for the dashboard's `load` (name -> factory).
        self.program_files: dict[str, Callable[[], Program]] = {}

    def serve(self, sock: socket.socket) -> None:
        with sock:
            text = b""
            try:
                while True:
                    chunk = sock.recv(65536)
                    if not chunk:
                        break
                    text += chunk
                    if len(text) > MAX_SCRIPT:
                        self.controller.log.append("script client: program too large, closed")
                        return
                    program = complete_program(text)
                    if program is not None:
                        self.submit(program)
                        text = b""
            except OSError:
                return

    def submit(self, source: str) -> None:
        from ecd_robot.emulator.control_script import recognise

        self.received.append(source)
        program = recognise(source)
        if program is None:
            first = source.strip().splitlines()[0][:80] if source.strip() else "(empty)"
            self.controller.log.append(
                f"script refused: the emulator models ur_rtde's control script only ({first})"
            )
            return
        self.controller.run_program(program)


def complete_program(text: bytes) -> str | None:
    """The script text once a whole program has arrived: a `def`/`sec` block closed by its
    `end` at column 0 (what the controller waits for before compiling)."""
    source = text.decode(errors="replace")
    lines = source.splitlines()
    opened = any(line.startswith(("def ", "sec ")) for line in lines)
    if opened and lines and lines[-1].strip() == "end" and not lines[-1].startswith((" ", "\t")):
        return source
    return None
