"""`python -m ecd_robot.emulator HOST [--task TASK] [--harness]`: serve an emulated UR
controller (in TASK's scene) until interrupted.

It prints one line when every port listens. With `--harness` (`process.EmulatorProcess`) its
standard input takes one command per line, the harness's hand on the world beyond the wire,
each answered by one JSON line on standard output (`UREmulator.handle_command`); the end of
that input (the harness gone) stops it.
"""

from __future__ import annotations

import json
import signal
import sys
import threading

from ecd_robot.emulator.server import UREmulator


def main(argv: list[str]) -> int:
    harness = "--harness" in argv
    argv = [a for a in argv if a != "--harness"]
    task = None
    if "--task" in argv:
        at = argv.index("--task")
        task = argv[at + 1]
        del argv[at : at + 2]
    host = argv[0] if argv else "127.0.0.1"
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    with UREmulator(host, task=task) as emulator:
        ports = ", ".join(f"{name} {port}" for name, port in vars(emulator.ports).items())
        print(f"UR controller emulator on {host}: {ports}", flush=True)

        def commands() -> None:
            for line in sys.stdin:
                if line.strip():
                    print(json.dumps(emulator.handle_command(line.strip())), flush=True)
            done.set()  # the harness closed its end: it is gone

        if harness:
            threading.Thread(target=commands, daemon=True).start()
        done.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
