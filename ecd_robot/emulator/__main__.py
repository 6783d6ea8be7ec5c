"""`python -m ecd_robot.emulator HOST`: serve an emulated UR controller until interrupted.

It prints one line when every port listens. Its standard input takes one command per line,
the test harness's hand on the world beyond the wire (`process.EmulatorProcess`), each
answered by one JSON line on standard output (`emulator.handle_command`).
"""

from __future__ import annotations

import json
import signal
import sys
import threading

from ecd_robot.emulator.server import UREmulator


def main(argv: list[str]) -> int:
    host = argv[0] if argv else "127.0.0.1"
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    with UREmulator(host) as emulator:
        ports = ", ".join(f"{name} {port}" for name, port in vars(emulator.ports).items())
        print(f"UR controller emulator on {host}: {ports}", flush=True)

        def commands() -> None:
            for line in sys.stdin:
                if line.strip():
                    print(json.dumps(emulator.handle_command(line.strip())), flush=True)
            if not sys.stdin.isatty():
                done.set()  # the harness closed its end: it is gone

        if sys.stdin is not None and not sys.stdin.isatty():
            threading.Thread(target=commands, daemon=True).start()
        done.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
