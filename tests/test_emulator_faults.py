"""Faults on the wire, through the unmodified RtdeUR5eDriver and the real ur_rtde 1.6.5 against
the UR controller emulator: each ends in the driver's documented safe state (a DriverError that
names the cause, or the control stack's SafetyStop) and the controller's own reaction (its
watchdog stopping the program; a protective stop that only a person's unlock clears)."""

from __future__ import annotations

import contextlib
import functools
import gc
import os
import time

import numpy as np
import pytest
from conftest import PATIENT_SAFETY, PATIENT_WATCHDOG_HZ, wait_for

from ecd_robot.control.control import ControlStack
from ecd_robot.control.safety import SafetyLayer
from ecd_robot.drivers.base import DriverError, ProtectiveStopError
from ecd_robot.drivers.rtde_driver import RtdeUR5eDriver
from ecd_robot.emulator.process import EmulatorProcess
from ecd_robot.robot.kinematics import HOME_Q


@pytest.fixture
def robot(request):
    """(emulator, a connected driver); the driver lets go before the emulator goes (ur_rtde's
    threads abort the process when a controller vanishes under a live control interface)."""
    emulator = EmulatorProcess().start()
    rate = getattr(request, "param", PATIENT_WATCHDOG_HZ)  # a test may ask for one (indirect)
    driver = RtdeUR5eDriver(emulator.host, watchdog_hz=rate)
    try:
        driver.connect()
    except BaseException:
        emulator.close()
        raise
    yield emulator, driver
    with contextlib.suppress(DriverError):
        driver.disconnect()
    # A failed command's traceback can hold ur_rtde's interfaces in reference cycles, alive
    # (their threads polling a closed link) until the collector runs: the likely cause, not
    # proven, of later tests' real-time loops starving now and then.
    gc.collect()
    emulator.close()


def servo_until_error(driver: RtdeUR5eDriver, inject, at: int = 100, cycles: int = 1500):
    """Stream a slow ramp; call `inject()` at cycle `at`; return the DriverError it ends in."""
    q = HOME_Q.copy()
    with pytest.raises(DriverError) as caught:
        for k in range(cycles):
            if k == at:
                inject()
            q[0] = HOME_Q[0] + 0.0001 * k
            driver.servo_joint(q)
    return caught.value


# The driver's side of a dropped link runs in a child process: after the drop, ur_rtde's control
# interface reconnects in a loop and can hold the interpreter while it does (seen once: the test
# process hung until the emulator was killed); a child that hangs is killed at its timeout.
DROP_SCENARIO = """
import json, sys
import numpy as np
from ecd_robot.drivers.base import DriverError
from ecd_robot.drivers.rtde_driver import RtdeUR5eDriver
from ecd_robot.robot.kinematics import HOME_Q
driver = RtdeUR5eDriver(sys.argv[1])
driver.connect()
q, error = HOME_Q.copy(), None
try:
    for k in range(1500):
        if k == 100:
            print("drop", flush=True)
            sys.stdin.readline()  # the harness has dropped every connection
        q[0] = HOME_Q[0] + 0.0001 * k
        driver.servo_joint(q)
except DriverError as exc:
    error = str(exc)
try:
    driver.disconnect()
except DriverError:
    pass
print(json.dumps({"error": error}), flush=True)
"""


def first_line(child, timeout: float) -> str:
    """The child's first output line, or a failure after `timeout` (never a hang)."""
    import threading

    line: list[str] = []
    reader = threading.Thread(target=lambda: line.append(child.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout)
    assert line, f"the driver's child process said nothing within {timeout} s"
    return line[0].strip()


class LibraryCrashed(Exception):
    """The scenario's child was killed by a signal inside ur_rtde, before it could report."""


def run_scenario(scenario: str, emulator: EmulatorProcess, cue: str, inject) -> dict:
    """Run `scenario` (a script taking the emulator's host) in a child process: when it prints
    `cue`, `inject()` the fault and let it go on; its last output line is its JSON result."""
    import json
    import subprocess
    import sys

    child = subprocess.Popen(
        [sys.executable, "-c", scenario, emulator.host],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert first_line(child, timeout=60) == cue
        inject()
        child.stdin.write("\n")
        child.stdin.flush()
        out, err = child.communicate(timeout=60)
    finally:
        child.kill()
    lines = out.strip().splitlines()
    if not lines and child.returncode < 0:
        raise LibraryCrashed(f"signal {-child.returncode}: {err.strip()[-300:]}")
    assert lines, f"the scenario reported nothing (exit {child.returncode}): {err[-1000:]}"
    return json.loads(lines[-1])


# ur_rtde itself sometimes dies on a dropped link: 3 of 55 scenario children against the
# emulator (2026-12-18) were killed by SIGSEGV or SIGABRT while its control interface
# reconnected, one of them after it had reported (the driver's docstring: no Python code can
# catch that); one full test run failed on it. Such a run says nothing about our driver: the
# scenario is run again on a fresh emulator, up to three times.
DROP_ATTEMPTS = 3


def test_a_connection_dropped_mid_servo_ends_in_a_lost_link_and_the_watchdog_stops_the_arm():
    crashes = []
    for _ in range(DROP_ATTEMPTS):
        with EmulatorProcess() as emulator:
            try:
                result = run_scenario(
                    DROP_SCENARIO, emulator, "drop", lambda: emulator.command("drop")
                )
            except LibraryCrashed as crash:
                crashes.append(str(crash))
                continue
            error = result["error"]
            assert error is not None
            assert "lost the RTDE connection" in error or "no longer running" in error
            # The controller's side: with no more kicks, its watchdog stops the program.
            wait_for(lambda: emulator.command("state")["program"] is None)
            log = emulator.command("state")["log"]
            assert any("watchdog" in line or "stop" in line for line in log)
            return
    pytest.fail(f"ur_rtde crashed in all {DROP_ATTEMPTS} attempts: {crashes}")


@pytest.mark.parametrize("fault", ["emergency_stop", "safeguard_stop"])
def test_a_safety_stop_mid_servo_is_named(robot, fault):
    emulator, driver = robot
    error = servo_until_error(driver, lambda: emulator.command(fault))
    expected = {"emergency_stop": "emergency-stopped", "safeguard_stop": "SAFEGUARD_STOP"}
    assert expected[fault] in str(error)
    if fault == "emergency_stop":
        assert driver.read_state().emergency_stop


def test_the_program_stopped_from_the_dashboard_ends_the_servo(robot):
    import dashboard_client

    emulator, driver = robot
    dashboard = dashboard_client.DashboardClient(emulator.host)
    dashboard.connect()
    error = servo_until_error(driver, dashboard.stop)
    dashboard.disconnect()
    assert "no longer running" in str(error)


@pytest.mark.parametrize("robot", [20.0], indirect=True, ids=["real 20 Hz watchdog"])
def test_an_expired_watchdog_stops_the_program(robot):
    emulator, driver = robot
    driver.servo_joint(HOME_Q)
    time.sleep(6 / driver.watchdog_hz)  # the host stalls: no servoJ and no kick for 6 periods
    # The emulated controller has stopped the program by now, unless it got no CPU itself.
    wait_for(lambda: emulator.command("state")["program"] is None)
    with pytest.raises(DriverError, match="no longer running"):
        driver.servo_joint(HOME_Q)
    assert any("watchdog" in line for line in emulator.command("state")["log"])


def test_a_protective_stop_is_left_to_a_person_and_a_reconnect_waits_for_the_unlock(robot):
    import dashboard_client

    emulator, driver = robot
    error = servo_until_error(driver, lambda: emulator.command("protective_stop"))
    assert isinstance(error, ProtectiveStopError)
    driver.disconnect()
    with pytest.raises(ProtectiveStopError):
        driver.connect()  # the driver never clears it
    dashboard = dashboard_client.DashboardClient(emulator.host)
    dashboard.connect()
    deadline = time.monotonic() + 15.0
    while True:  # the controller refuses the unlock for 5 s after the stop
        try:
            dashboard.unlockProtectiveStop()
            break
        except RuntimeError as exc:
            assert "Cannot unlock protective stop until 5s" in str(exc)
            assert time.monotonic() < deadline
            time.sleep(0.5)
    dashboard.disconnect()
    driver.connect()
    driver.servo_joint(HOME_Q)
    assert not driver.read_state().stopped


# The latency scenario's driver and stack run in a child process of their own: in this one,
# after other emulator tests, its real-time loop was starved now and then (an order-dependent
# failure in 1 of 3 runs that never showed alone; cause not found), which a fresh interpreter
# rules out.
LATENCY_SCENARIO = """
import json, sys
import numpy as np
from ecd_robot.control.control import ControlStack, SafetyStop
from ecd_robot.control.safety import SafetyConfig, SafetyLayer, tcp_position
from ecd_robot.drivers.base import DriverError
from ecd_robot.drivers.rtde_driver import RtdeUR5eDriver
from ecd_robot.robot.kinematics import HOME_Q
driver = RtdeUR5eDriver(sys.argv[1], watchdog_hz=5.0)
driver.connect()
stack = ControlStack(driver, SafetyLayer(SafetyConfig(watchdog_timeout=0.5)))
stack.start()
print("ready", flush=True)
sys.stdin.readline()  # the harness has switched the latency on
goal = tcp_position(HOME_Q) + np.array([0.03, 0.0, -0.02])
try:
    state = stack.move_to(goal, tolerance=2e-3, timeout=20.0)
    result = {"ended": "arrived", "error_m": float(np.linalg.norm(state.tcp_position - goal))}
except SafetyStop as exc:
    result = {"ended": "safety", "detail": str(exc)}
except DriverError as exc:
    result = {"ended": "driver", "detail": str(exc)}
try:
    driver.disconnect()
except DriverError:
    pass
print(json.dumps(result), flush=True)
"""


@pytest.mark.parametrize(("latency", "stops"), [(0.01, False), (0.2, True)])
def test_state_latency_onset_above_the_stale_limit_stops_the_stack(latency, stops):
    with EmulatorProcess() as emulator:
        inject = functools.partial(emulator.command, f"delay receive {latency}")
        result = run_scenario(LATENCY_SCENARIO, emulator, "ready", inject)
        log = emulator.command("state")["log"]
    if stops:  # a 200 ms gap in the stream at its onset: the stale-state rule (0.1 s)
        assert result["ended"] == "safety" and "stale_state" in result["detail"], (result, log)
    else:  # 10 ms: the move completes
        assert result["ended"] == "arrived" and result["error_m"] < 2e-3, (result, log)


def test_ecd_robot_jog_live_moves_the_emulated_arm():
    from typer.testing import CliRunner

    from ecd_robot.cli import app

    with EmulatorProcess() as emulator:
        before = np.array(emulator.command("state")["q"])
        result = CliRunner().invoke(
            app,
            ["robot", "jog", "--x", "0.02", "--y", "0", "--z", "-0.03", "--relative",
             "--robot-ip", emulator.host, "--live", "--yes"],
        )  # fmt: skip
        assert result.exit_code == 0, result.output
        assert "moved:" in result.output
        after = np.array(emulator.command("state")["q"])
    assert np.abs(after - before).max() > 0.01  # the arm in the emulator moved


def test_the_emulator_serves_only_a_loopback_address():
    from typer.testing import CliRunner

    from ecd_robot.cli import app

    result = CliRunner().invoke(app, ["robot", "emulate", "--host", "10.0.0.1"])
    assert result.exit_code != 0 and "loopback address only" in result.output


REALTIME_LOAD_PER_CORE = 2  # runnable tasks per core above which the real-time episode is skipped


def skip_on_an_overloaded_host() -> None:
    """A whole episode through the wire is a real-time run: the stack paces its stream by the
    host's clock, the emulated controller's clock falls behind when the host is short of CPU, and
    the arm's moves then run short (or fast) in controller time. Beside four trainings (load ~7
    on 2 cores) the clock ran at 0.68-0.83 of real time and the episode ran out of steps or hit
    a workspace stop, and once it failed with the load under 6 (three trainings beside it); CI's
    suite alone passes (two trainings beside the emulator benchmark loaded the host to 3.7,
    under this guard). Skipped, saying so, above 2 runnable tasks per core: a condition of the host,
    read before the test, never of its outcome."""
    load, cores = os.getloadavg()[0], os.cpu_count() or 1
    if load > REALTIME_LOAD_PER_CORE * cores:
        pytest.skip(
            f"real-time episode: the host's 1-minute load is {load:.1f} on {cores} cores "
            f"(above {REALTIME_LOAD_PER_CORE * cores}); the emulated controller's clock would "
            "lag real time"
        )


def test_a_scripted_push_back_episode_through_rtde_with_true_observations_succeeds():
    """The deployment loop end to end through the wire: the scripted expert acts on the
    emulator's ground truth, the stack streams servoJ through the real ur_rtde, the puck in the
    emulator's push-back scene reaches its goal, and the tool's force comes back over RTDE.

    Push-back, not push: push's expert slips the gripped puck down its pads into the table (an
    80 N press; 107-117 N in the simulated deployment, 150 N in its grasp here), and the
    emulator's controller clock runs 10-20% slow on this 2-core machine while the stack paces
    its stream by the host's clock, so its moves run faster in controller time: push crossed
    the 150 N stop in 1 of 3 runs just after a training stopped, 2 of 4 beside two busy loops
    (CI's failure). Push-back's expert presses 35-43 N at most."""
    from ecd_robot.control.control import ControlConfig
    from ecd_robot.deploy.loop import move_to_start, truth_loop
    from ecd_robot.deploy.policies import scripted_policy
    from ecd_robot.perception.observation import observation_12d
    from ecd_robot.world.tasks import task_scene

    skip_on_an_overloaded_host()
    scene = task_scene("push-back-v3")
    # Made before the arm is started: building Meta-World's expert takes ~0.15 s, longer than
    # the stack's loop watchdog (and the controller's) allows between two cycles.
    policy = scripted_policy("push-back-v3")
    forces: list[float] = []
    with EmulatorProcess(task="push-back-v3") as emulator:
        assert emulator.command("place 1")["placed"]
        driver = RtdeUR5eDriver(emulator.host, watchdog_hz=PATIENT_WATCHDOG_HZ)
        driver.connect()
        try:
            stack = ControlStack(driver, SafetyLayer(PATIENT_SAFETY), ControlConfig(policy_hz=10.0))
            stack.start()
            move_to_start(stack, scene)
            host_start, controller_start = time.monotonic(), emulator.command("state")["time"]
            latest: dict = {}

            def observe(tcp_base: np.ndarray) -> np.ndarray:
                latest.update(emulator.command("task"))  # one look per step: the cycles wait
                forces.append(float(np.linalg.norm(stack.state.tcp_force)))
                return observation_12d(scene, tcp_base, latest["objects_mw"], latest["goal_mw"])

            def succeeded() -> bool:  # after the step's cycles: the truth as they left it
                return bool(emulator.command("task")["success"])

            outcome = truth_loop(
                stack, observe, policy, max_steps=200, policy_hz=10.0, succeeded=succeeded,
            )  # fmt: skip
        finally:
            driver.disconnect()
        state = emulator.command("state")
    pace = (state["time"] - controller_start) / (time.monotonic() - host_start)
    stops = [(e.rule, e.detail) for e in outcome.events if e.action == "stop"]
    why = (outcome.ended_by, outcome.steps, stops, state["log"][-3:], f"clock pace {pace:.2f}")
    assert outcome.ended_by == "success", why
    assert outcome.succeeded and outcome.steps < 200
    # The emulated arm's contact force, as actual_TCP_force through ur_rtde: the puck pushes.
    assert max(forces) > 1.0, max(forces)


def test_move_home_is_an_asynchronous_movej_kept_alive_by_the_driver(robot):
    """The driver's moveJ home: asynchronous, with the watchdog kicked throughout (the script's
    watchdog watches while the program runs, moving or not): it arrives, the program running."""
    emulator, driver = robot
    target = HOME_Q + np.array([0.3, -0.2, 0.2, 0.0, 0.1, 0.0])
    driver.move_home(target, speed=0.5, acceleration=1.0)  # ~0.8 s of motion
    state = driver.read_state()
    assert np.abs(state.q - target).max() < 2e-3
    assert emulator.command("state")["program"] == "rtde_control"


def test_a_taken_address_is_refused_if_given_and_replaced_if_picked():
    from ecd_robot.emulator.process import EmulatorError

    with EmulatorProcess() as first:
        with pytest.raises(EmulatorError, match="Address already in use"):
            EmulatorProcess(host=first.host).start()  # the caller's address: refused
        picked = EmulatorProcess()
        picked.host = first.host  # as if another process took the picked address meanwhile
        with picked:
            assert picked.host != first.host and picked.command("state")["ok"]
