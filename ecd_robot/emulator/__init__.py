"""A UR controller emulator that the real ur_rtde library connects to (`server.UREmulator`)."""
