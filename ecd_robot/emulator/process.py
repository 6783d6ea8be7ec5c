"""The emulator in a process of its own, as the real ur_rtde needs it: ur_rtde's constructors
hold Python's interpreter lock while they wait for the controller's answers, so an emulator in
the same process can never answer them (measured: `RTDEReceiveInterface` hung until killed)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from typing import Any

from ecd_robot.emulator.server import free_loopback_host

START_TIMEOUT_S = 60.0


class EmulatorError(RuntimeError):
    """The emulator process did not start, or stopped answering its harness."""


class EmulatorProcess:
    """`with EmulatorProcess() as emu:` a UR controller emulator on `emu.host` (a free loopback
    address, standard ports) in a child process; `emu.command("protective_stop")` reaches
    beyond the wire."""

    def __init__(self, host: str | None = None, task: str | None = None) -> None:
        self.host = host or free_loopback_host()
        self.task = task
        self._proc: subprocess.Popen[str] | None = None
        self._lock = threading.Lock()

    def start(self) -> EmulatorProcess:
        env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "ecd_robot.emulator", self.host, "--harness",
             *(["--task", self.task] if self.task else [])],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True, env=env,
        )  # fmt: skip
        banner = self._read_line(START_TIMEOUT_S)
        if not banner.startswith("UR controller emulator on"):
            raise EmulatorError(f"the emulator did not start: {banner or self._stderr()}")
        return self

    def _read_line(self, timeout: float) -> str:
        assert self._proc is not None and self._proc.stdout is not None
        result: list[str] = []
        reader = threading.Thread(target=lambda: result.append(self._proc.stdout.readline()))
        reader.daemon = True
        reader.start()
        reader.join(timeout)
        if not result:
            raise EmulatorError(f"the emulator sent nothing within {timeout:g} s")
        return result[0].strip()

    def _stderr(self) -> str:
        if self._proc is None or self._proc.poll() is None:
            return "(still running)"
        return (self._proc.stderr.read() if self._proc.stderr else "")[-2000:]

    def command(self, line: str, timeout: float = 10.0) -> dict[str, Any]:
        """One harness command (`UREmulator.handle_command`) and its JSON answer."""
        with self._lock:
            if self._proc is None or self._proc.poll() is not None:
                raise EmulatorError(f"the emulator is not running: {self._stderr()}")
            assert self._proc.stdin is not None
            self._proc.stdin.write(line + "\n")
            self._proc.stdin.flush()
            return json.loads(self._read_line(timeout))

    def close(self) -> None:
        if self._proc is None:
            return
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(5)
        for stream in (self._proc.stdin, self._proc.stdout, self._proc.stderr):
            if stream is not None:
                stream.close()
        self._proc = None

    def __enter__(self) -> EmulatorProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
