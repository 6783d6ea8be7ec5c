"""The dashboard server (port 29999): one text command per line, one reply line each, in the
wording of UR's dashboard server (e-Series 5.x). A command it does not know gets the real
server's "could not understand" reply; the connection stays open."""

from __future__ import annotations

import socket

from ecd_robot.emulator.controller import (
    ROBOT_MODE_NAMES,
    SAFETY_NAMES,
    SAFETY_PROTECTIVE_STOP,
    EmulatedController,
)
from ecd_robot.emulator.rtde_server import CONTROLLER_VERSION

GREETING = "Connected: Universal Robots Dashboard Server"
SERIAL_NUMBER = "20205500000"
MAX_LINE = 4096


class Dashboard:
    """Answers dashboard commands against the controller."""

    def __init__(self, controller: EmulatedController, programs: dict[str, object]) -> None:
        self.controller = controller
        # Program files the controller has (`load NAME`), name -> a Program factory.
        self.programs = programs

    def serve(self, sock: socket.socket) -> None:
        with sock:
            try:
                sock.sendall((GREETING + "\n").encode())
                buffer = b""
                while True:
                    chunk = sock.recv(1024)
                    if not chunk:
                        return
                    buffer += chunk
                    if len(buffer) > MAX_LINE and b"\n" not in buffer:
                        return  # a line no dashboard client sends: close
                    while b"\n" in buffer:
                        line, buffer = buffer.split(b"\n", 1)
                        reply = self.answer(line.decode(errors="replace").strip())
                        sock.sendall((reply + "\n").encode())
                        if reply == "Disconnected":
                            return
            except OSError:
                return

    def answer(self, command: str) -> str:
        c = self.controller
        lower = command.lower()
        with c.lock:
            mode = c.outputs["robot_mode"]
            if lower == "robotmode":
                return f"Robotmode: {ROBOT_MODE_NAMES.get(mode, mode)}"  # type: ignore[arg-type]
            if lower in ("safetymode", "safetystatus"):
                label = "Safetymode" if lower == "safetymode" else "Safetystatus"
                return f"{label}: {SAFETY_NAMES.get(c.safety_mode, c.safety_mode)}"
            if lower == "power on":
                c.powered = True
                return "Powering on"
            if lower == "power off":
                c.stop_program("power off")
                c.powered, c.brakes_released = False, False
                return "Powering off"
            if lower == "brake release":
                if not c.powered:
                    c.powered = True
                c.brakes_released = True
                return "Brake releasing"
            if lower == "unlock protective stop":
                return c.unlock_protective_stop()
            if lower == "close safety popup":
                return "closing safety popup"
            if lower == "close popup":
                return "closing popup"
            if lower == "is in remote control":
                return "true"
            if lower == "running":
                return f"Program running: {str(c.program is not None).lower()}"
            if lower == "programstate":
                if c.program is not None:
                    return f"PLAYING {c.program.name}"
                return f"STOPPED {c.loaded_program or '<unnamed>'}"
            if lower == "get loaded program":
                return (
                    f"Loaded program: {c.loaded_program}"
                    if c.loaded_program
                    else ("No program loaded")
                )
            if lower.startswith("load "):
                name = command[5:].strip()
                if name not in self.programs:
                    return f"File not found: {name}"
                c.loaded_program = name
                return f"Loading program: {name}"
            if lower == "play":
                if not c.loaded_program or c.safety_mode != 1 or not c.brakes_released:
                    return "Failed to execute: play"
                c.run_program(self.programs[c.loaded_program]())  # type: ignore[operator]
                return "Starting program"
            if lower == "stop":
                if c.program is None:
                    return "Failed to execute: stop"
                c.stop_program("dashboard stop")
                return "Stopped"
            if lower == "pause":
                return "Failed to execute: pause" if c.program is None else "Pausing program"
            if lower == "get robot model":
                return "UR5"
            if lower == "get serial number":
                return SERIAL_NUMBER  # ur_rtde's constructor insists on digits
            if lower == "polyscopeversion":
                return "URSoftware {}.{}.{}.{} (emulated by ecd)".format(*CONTROLLER_VERSION)
            if lower == "quit":
                return "Disconnected"
            if lower == "restart safety":
                if c.safety_mode == SAFETY_PROTECTIVE_STOP:
                    return c.unlock_protective_stop()
                return "Restarting safety"
        return f"could not understand: '{command}'"
