"""`UREmulator`: the emulated controller and every port a UR controller serves, on localhost.

    with UREmulator("127.0.0.1") as robot:
        rtde_receive.RTDEReceiveInterface("127.0.0.1")   # the real ur_rtde library

Ports: RTDE (30004), the dashboard (29999), and the primary, secondary and real-time client
interfaces (30001-30003), which take URScript programs (`script_ports.py`). ur_rtde's
interfaces take no port (only the dashboard client does): they always connect to these. So
emulators that run side by side (tests) each take their own loopback address, any of
127.0.0.0/8 on Linux (`free_loopback_host`), on the standard ports.
"""

from __future__ import annotations

import random
import socket
from dataclasses import dataclass

from ecd_robot.emulator.controller import (
    SAFETY_PROTECTIVE_STOP,
    SAFETY_ROBOT_EMERGENCY_STOP,
    SAFETY_SAFEGUARD_STOP,
    EmulatedController,
)
from ecd_robot.emulator.dashboard import Dashboard
from ecd_robot.emulator.rtde_server import InputOwnership, Listener, RtdeSession, SessionFaults
from ecd_robot.emulator.script_ports import ScriptPort
from ecd_robot.emulator.task_world import TaskWorld


@dataclass(frozen=True)
class Ports:
    rtde: int
    dashboard: int
    primary: int
    secondary: int
    realtime: int


STANDARD_PORTS = Ports(rtde=30004, dashboard=29999, primary=30001, secondary=30002, realtime=30003)


def free_loopback_host(rng: random.Random | None = None) -> str:
    """A loopback address whose standard UR ports are all free (for an emulator of its own)."""
    rng = rng or random.Random()
    for _ in range(50):
        host = f"127.{rng.randrange(1, 255)}.{rng.randrange(0, 256)}.{rng.randrange(1, 255)}"
        try:
            for port in vars(STANDARD_PORTS).values():
                with socket.create_server((host, port)):
                    pass
        except OSError:
            continue
        return host
    raise OSError("no loopback address with the UR ports free was found in 50 tries")


ROLES = ("receive", "control", "io", "all")


def _check_role(role: str) -> None:
    if role not in ROLES:
        raise ValueError(f"role {role!r}: one of {', '.join(ROLES)}")


class UREmulator:
    """The controller and its servers; a context manager (leaving it closes every port)."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        ports: Ports = STANDARD_PORTS,
        controller: EmulatedController | None = None,
        task: str | None = None,
    ) -> None:
        self.host = host
        # With a task, the arm stands in that task's scene (`sim/scenes.py`: table, objects,
        # goal), placed by the harness (`place SEED`) and watched through it (`task`).
        self.task = TaskWorld(task) if task is not None else None
        if controller is None:
            arm = self.task.arm() if self.task is not None else None
            controller = EmulatedController(arm)
        self.controller = controller
        self.faults = SessionFaults()
        self._inputs = InputOwnership()
        self._requested = ports
        self.sessions: list[RtdeSession] = []
        self.listeners: dict[str, Listener] = {}

    def start(self) -> UREmulator:
        c = self.controller
        c.start()
        self.scripts = ScriptPort(c)
        self.dashboard = Dashboard(c, self.scripts.program_files)
        want = self._requested
        try:
            handlers = {
                "rtde": self._serve_rtde,
                "dashboard": self.dashboard.serve,
                "primary": self.scripts.serve,
                "secondary": self.scripts.serve,
                "realtime": self.scripts.serve,
            }
            for name, handler in handlers.items():
                port = getattr(want, name)
                self.listeners[name] = Listener(self.host, port, handler, name)
        except OSError:
            self.close()
            raise
        return self

    @property
    def ports(self) -> Ports:
        return Ports(**{name: listener.port for name, listener in self.listeners.items()})

    def _serve_rtde(self, sock: socket.socket) -> None:
        session = RtdeSession(sock, self.controller, self._inputs, faults=self.faults)
        self.sessions.append(session)
        session.serve()

    def drop_connections(self) -> None:
        """Every client connection closed at once, as when the network cable is pulled."""
        for listener in self.listeners.values():
            listener.drop_connections()

    def handle_command(self, line: str) -> dict[str, object]:
        """The harness's commands (faults beyond the wire, and a look at the controller):
        `state`, `protective_stop`, `safeguard_stop`, `emergency_stop`, `release_safeguard`,
        `release_emergency_stop`, `stall ROLE on|off`, `delay ROLE SECONDS` (ROLE: receive,
        control, io or all), `drop`, `servo_arrivals` (host times of the servoJ packages
        since the last call); with a task: `place SEED` (a random task state, as an episode
        starts) and `task` (its ground truth: objects, goal, success)."""
        c = self.controller
        word, _, argument = line.partition(" ")
        try:
            if word == "state":
                with c.lock:
                    return {
                        "ok": True, "q": list(c.outputs["actual_q"]),  # type: ignore[arg-type]
                        "time": c.time, "safety_mode": c.safety_mode,
                        "robot_mode": c.outputs["robot_mode"],
                        "program": c.program.name if c.program is not None else None,
                        "digital_outputs": c.digital_outputs,
                        "gripper_closed": bool(c.arm._gripper_closed), "log": c.log[-20:],
                    }  # fmt: skip
            if word in ("protective_stop", "safeguard_stop", "emergency_stop"):
                mode = {"protective_stop": SAFETY_PROTECTIVE_STOP,
                        "safeguard_stop": SAFETY_SAFEGUARD_STOP,
                        "emergency_stop": SAFETY_ROBOT_EMERGENCY_STOP}[word]  # fmt: skip
                c.safety_stop(mode, f"{word.replace('_', ' ')} (injected)")
            elif word == "release_safeguard":
                c.release_safeguard()
            elif word == "release_emergency_stop":
                c.release_emergency_stop()
            elif word == "stall":
                role, _, switch = argument.partition(" ")
                _check_role(role)
                (self.faults.stall.add if switch == "on" else self.faults.stall.discard)(role)
            elif word == "delay":
                role, _, seconds = argument.partition(" ")
                _check_role(role)
                self.faults.delay[role] = float(seconds)
            elif word == "drop":
                self.drop_connections()
            elif word in ("place", "task"):
                if self.task is None:
                    return {"ok": False, "error": "the emulator was started without a task"}
                with c.lock:
                    if word == "place":
                        self.task.place(c.arm, int(argument or 0))
                    return {"ok": True, **self.task.truth(c.arm)}
            elif word == "servo_arrivals":  # and forget them: the next call starts afresh
                with c.lock:
                    arrivals = list(c.servo_arrivals)
                    c.servo_arrivals.clear()
                return {"ok": True, "arrivals": arrivals}
            else:
                return {"ok": False, "error": f"unknown command {word!r}"}
        except Exception as exc:  # the harness gets an answer whatever went wrong
            return {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
        return {"ok": True}

    def close(self) -> None:
        for listener in self.listeners.values():
            listener.close()
        self.controller.close()

    def __enter__(self) -> UREmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
