"""The emulator in a process of its own, as the real ur_rtde needs it: ur_rtde's constructors
hold Python's interpreter lock while they wait for the controller's answers, so an emulator in
the same process can never answer them (measured: `RTDEReceiveInterface` hung until killed)."""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import tempfile
import threading
from typing import IO, Any

from ecd_robot.emulator.server import free_loopback_host

START_TIMEOUT_S = 60.0
_EOF = None  # what the reader queues when the child's output ends


class EmulatorError(RuntimeError):
    """The emulator process did not start, or stopped answering its harness."""


class EmulatorProcess:
    """`with EmulatorProcess() as emu:` a UR controller emulator on `emu.host` (a free loopback
    address, standard ports) in a child process; `emu.command("protective_stop")` reaches
    beyond the wire. One reader thread takes the child's output lines in order, so a command
    that timed out can never hand its late answer to the next one (each answer is matched to
    its command by order, and a timeout closes the channel)."""

    def __init__(self, host: str | None = None, task: str | None = None) -> None:
        self._pick_host = host is None  # ours to choose again if another process takes it
        self.host = host or free_loopback_host()
        self.task = task
        self._proc: subprocess.Popen[str] | None = None
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._lock = threading.Lock()
        self._stderr: IO[str] | None = None
        self._broken = ""

    def start(self) -> EmulatorProcess:
        """Start the child and wait for its banner. A free address picked here can be taken
        by another process before the child binds it: then a new one is tried (3 in all)."""
        for attempt in range(3):
            try:
                return self._start_once()
            except EmulatorError as exc:
                taken = "Address already in use" in str(exc)
                if not (taken and self._pick_host and attempt < 2):
                    raise
                self.host = free_loopback_host()
        raise AssertionError("unreachable")

    def _start_once(self) -> EmulatorProcess:
        self._lines, self._broken = queue.Queue(), ""
        env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
        # stderr to a file: a pipe nobody reads fills up and blocks the child's next write.
        self._stderr = tempfile.TemporaryFile("w+")  # noqa: SIM115 - closed in close()
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "ecd_robot.emulator", self.host, "--harness",
             *(["--task", self.task] if self.task else [])],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr,
            text=True, env=env,
        )  # fmt: skip
        threading.Thread(target=self._read, daemon=True, name="emulator-output").start()
        try:
            banner = self._next_line(START_TIMEOUT_S)
            if not banner.startswith("UR controller emulator on"):
                raise EmulatorError(f"the emulator did not start: {banner}")
        except BaseException:
            self.close()
            raise
        return self

    def _read(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        try:
            for line in self._proc.stdout:
                self._lines.put(line.strip())
        except (OSError, ValueError):
            pass  # closed under it by close()
        self._lines.put(_EOF)

    def _next_line(self, timeout: float) -> str:
        try:
            line = self._lines.get(timeout=timeout)
        except queue.Empty:
            self._broken = f"no answer within {timeout:g} s"
            raise EmulatorError(f"the emulator sent nothing within {timeout:g} s") from None
        if line is _EOF:
            self._broken = "its output ended"
            raise EmulatorError(f"the emulator's output ended: {self._stderr_tail()}")
        return line

    def _stderr_tail(self) -> str:
        if self._stderr is None:
            return ""
        self._stderr.flush()
        self._stderr.seek(0)
        return self._stderr.read()[-2000:]

    def command(self, line: str, timeout: float = 10.0) -> dict[str, Any]:
        """One harness command (`UREmulator.handle_command`) and its JSON answer."""
        with self._lock:
            if self._proc is None or self._proc.poll() is not None or self._broken:
                raise EmulatorError(
                    f"the emulator is not answering ({self._broken or 'not running'}): "
                    f"{self._stderr_tail()}"
                )
            assert self._proc.stdin is not None
            self._proc.stdin.write(line + "\n")
            self._proc.stdin.flush()
            answer = self._next_line(timeout)
            try:
                return json.loads(answer)
            except json.JSONDecodeError as exc:
                self._broken = f"a line that is not an answer: {answer[:200]!r}"
                raise EmulatorError(f"the emulator answered {answer[:200]!r}") from exc

    def close(self) -> None:
        if self._proc is not None:
            if self._proc.poll() is None:
                self._proc.terminate()
                try:
                    self._proc.wait(5)
                except subprocess.TimeoutExpired:
                    self._proc.kill()
                    self._proc.wait(5)
            for stream in (self._proc.stdin, self._proc.stdout):
                if stream is not None:
                    stream.close()
            self._proc = None
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None

    def __enter__(self) -> EmulatorProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
