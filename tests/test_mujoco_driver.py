"""The simulated UR5e driver: servoJ-like lag, protective stops that stay, injected faults."""

import numpy as np
import pytest

from ecd_robot.control.control import ControlConfig, ControlStack, SafetyStop
from ecd_robot.control.safety import SafetyConfig, SafetyLayer, tcp_position
from ecd_robot.drivers.base import DriverError, ProtectiveStopError, ServoSettings
from ecd_robot.drivers.mujoco_driver import FaultInjection, MujocoUR5eDriver
from ecd_robot.robot import ur5e_description as desc
from ecd_robot.robot.kinematics import HOME_Q
from ecd_robot.robot.trajectory import JointTrajectory


def stream(driver, trajectory, seconds):
    errors = []
    end = driver.now() + seconds
    while driver.now() < end:
        command = trajectory.sample(driver.now() + driver.settings.period).position
        driver.servo_joint(command)
        errors.append(np.abs(command - driver.read_state().q).max())
    return np.array(errors)


@pytest.mark.parametrize("lookahead", [0.03, 0.1])
def test_the_arm_follows_a_stream_with_a_lag_of_about_the_lookahead(lookahead):
    with MujocoUR5eDriver(ServoSettings(lookahead_time=lookahead)) as driver:
        trajectory = JointTrajectory(HOME_Q, driver.now())
        target = HOME_Q + np.array([0.4, -0.2, 0.3, 0.2, -0.2, 0.5])
        trajectory.set_target(target, driver.now())
        errors = stream(driver, trajectory, 2.5)
        # Peak lag ~ speed x lookahead (1 rad/s planner limit), then it settles on the target.
        assert 0.5 * lookahead < errors.max() < 1.6 * lookahead
        assert np.abs(driver.read_state().q - target).max() < 1e-4


def test_a_collision_is_a_protective_stop_that_stays_until_cleared():
    with MujocoUR5eDriver() as driver:
        trajectory = JointTrajectory(HOME_Q, driver.now())
        down = HOME_Q + np.array([0.0, 0.6, 0.7, 0.0, 0.0, 0.0])  # the tool 3 cm into the table
        trajectory.set_target(down, driver.now())
        with pytest.raises(ProtectiveStopError, match="protective-stopped"):
            stream(driver, trajectory, 3.0)
        state = driver.read_state()
        assert state.protective_stop
        assert "contact force" in state.extra["protective_stop_reason"]
        for _ in range(100):  # time passes; nothing resets it
            driver.idle()
        assert driver.read_state().protective_stop
        with pytest.raises(ProtectiveStopError):
            driver.servo_joint(state.q)
        driver.clear_protective_stop()  # a person's deliberate action
        driver.servo_joint(driver.read_state().q)
        assert not driver.read_state().protective_stop


def test_a_target_the_arm_cannot_follow_protective_stops():
    with MujocoUR5eDriver() as driver:
        with pytest.raises(ProtectiveStopError):
            driver.servo_joint(HOME_Q + 0.3)  # 0.3 rad in 2 ms
            driver.servo_joint(HOME_Q + 0.3)
        assert "joint speed limit" in driver.read_state().extra["protective_stop_reason"]


def test_a_blocked_arm_protective_stops_on_position_deviation():
    with MujocoUR5eDriver() as driver:
        shoulder_lift = driver.model.joint(desc.JOINT_NAMES[1]).dofadr[0]
        driver.data.qfrc_applied[shoulder_lift] = -400.0  # an external push beyond the servo
        with pytest.raises(ProtectiveStopError):
            for _ in range(200):
                driver.servo_joint(HOME_Q)
        assert "deviation" in driver.read_state().extra["protective_stop_reason"]


def test_dropped_cycles_hold_the_last_target():
    faults = FaultInjection(dropped_cycles=set(range(100, 150)))
    with MujocoUR5eDriver(faults=faults) as driver:
        trajectory = JointTrajectory(HOME_Q, driver.now())
        target = HOME_Q + 0.2
        trajectory.set_target(target, driver.now())
        stream(driver, trajectory, 2.0)
        assert np.abs(driver.read_state().q - target).max() < 1e-4


def make_stack(faults=None, dry_run=False, **safety):
    driver = MujocoUR5eDriver(faults=faults)
    driver.connect()
    stack = ControlStack(driver, SafetyLayer(SafetyConfig(**safety)), dry_run=dry_run)
    stack.start()
    return stack


def test_stack_reaches_a_tcp_target_and_tracks_at_rest():
    stack = make_stack()
    goal = tcp_position(HOME_Q) + np.array([0.08, -0.05, -0.1])
    state = stack.move_to(goal, tolerance=1e-3, timeout=5.0)
    assert np.linalg.norm(state.tcp_position - goal) < 1e-3
    for _ in range(250):
        stack.set_goal(goal)
        state = stack.cycle()
    assert np.linalg.norm(state.tcp_position - tcp_position(stack.q_sent)) < 2e-3


def test_dry_run_computes_but_never_moves_the_arm():
    stack = make_stack(dry_run=True)
    sent = []
    stack.on_cycle = lambda state, command: sent.append(command)
    goal = tcp_position(HOME_Q) + np.array([0.05, 0.0, -0.05])
    for _ in range(300):
        stack.set_goal(goal)
        stack.cycle()
    assert np.abs(sent[-1] - HOME_Q).max() > 0.01  # commands were computed...
    assert np.abs(stack.driver.read_state().q - HOME_Q).max() < 1e-6  # ...and none was sent


def test_the_stack_is_the_one_way_to_the_arm():
    """Deployment stops, gripper commands and what a recording hears all go through the stack:
    a stop of the deployment's own is logged and stops the driver; a fault latches, and the
    gripper is then refused like every other command; listeners hear only while listening."""
    stack = make_stack()
    cycles, events = [], []
    with stack.listening(on_cycle=lambda state, command: cycles.append(command),
                         on_event=events.append):  # fmt: skip
        for _ in range(5):
            stack.set_goal(tcp_position(HOME_Q))
            stack.cycle()
        stack.stop("perception", "markers [1] not seen")
    stack.cycle()  # after listening: heard by nobody
    assert len(cycles) == 5 and all(c.shape == (6,) for c in cycles)
    assert [(e.rule, e.action) for e in events] == [("perception", "stop")]
    assert not stack.safety.stopped  # the deployment's own stop ends an episode, latches nothing
    stack.set_gripper(True)
    assert stack.driver.read_state().gripper_closing  # sent: the fingers travel
    stack.stop("invalid_action", "policy action must be 4 finite numbers", fault=True)
    assert stack.safety.stopped
    with pytest.raises(SafetyStop, match="policy action must be 4 finite"):
        stack.set_gripper(False)  # refused after a stop: the fingers stay as they were
    assert stack.gripper_command is True
    assert stack.events[-1].rule == "gripper" and stack.events[-1].action == "refuse"


def test_a_latency_spike_is_a_late_cycle_not_a_jerk():
    stack = make_stack(faults=FaultInjection(latency_spikes={60: 0.02}))
    goal = tcp_position(HOME_Q) + np.array([0.05, 0.0, 0.0])
    commands = []
    stack.on_cycle = lambda state, command: commands.append(command)
    for _ in range(200):
        stack.set_goal(goal)
        stack.cycle()
    assert stack.timing.late_cycles == 1
    steps = np.abs(np.diff(np.array(commands), axis=0)).max(axis=1)
    assert steps.max() < 1.0 * 0.022 + 1e-6  # at most planner speed x the late interval


def test_a_long_stall_trips_the_watchdog():
    stack = make_stack(faults=FaultInjection(latency_spikes={30: 0.2}))
    with pytest.raises(SafetyStop, match="watchdog"):
        for _ in range(100):
            stack.cycle()


def test_a_frozen_state_stream_stops():
    stack = make_stack(faults=FaultInjection(freeze_state=(20, 10_000)))
    with pytest.raises(SafetyStop, match="stale_state"):
        for _ in range(200):
            stack.cycle()


def test_a_disconnect_mid_motion_is_a_clear_error():
    stack = make_stack(faults=FaultInjection(disconnect_at=50))
    goal = tcp_position(HOME_Q) + np.array([0.05, 0.0, 0.0])
    stopped = []
    stack.driver.stop = lambda: stopped.append(True)
    with pytest.raises(DriverError, match="lost the connection"):
        for _ in range(100):
            stack.set_goal(goal)
            stack.cycle()
    assert stopped  # the stack stopped the driver before reporting


def test_nan_goal_stops_the_robot():
    stack = make_stack()
    with pytest.raises(SafetyStop, match="invalid_target"):
        stack.move_to(np.array([np.nan, 0.5, 0.3]))
    assert stack.safety.stopped


def test_stale_goals_hold_then_stop():
    stack = make_stack()
    stack.set_goal(tcp_position(HOME_Q) + np.array([0.05, 0.0, 0.0]))
    with pytest.raises(SafetyStop, match="stale_target"):
        for _ in range(700):  # 1.4 s without a new goal
            stack.cycle()
    assert "stale_target" in [e.rule for e in stack.safety.events if e.action == "hold"]


def test_servo_period_must_match_the_physics():
    with pytest.raises(DriverError, match="multiple"):
        MujocoUR5eDriver(ServoSettings(period=0.003))


def test_control_config_keeps_the_planner_under_the_safety_caps():
    cfg, caps = ControlConfig(), SafetyConfig()
    assert cfg.trajectory.max_velocity < caps.max_joint_velocity
    assert cfg.trajectory.max_acceleration < caps.max_joint_acceleration
    assert cfg.tcp_speed < caps.max_tcp_speed


def finger_forces(driver) -> dict[str, float]:
    """Normal force (N) each finger presses on the scene's object."""
    import mujoco

    m, d, force = driver.model, driver.data, np.zeros(6)
    out = {"finger_left": 0.0, "finger_right": 0.0}
    for i in range(d.ncon):
        bodies = {m.body(m.geom_bodyid[g]).name for g in (d.contact[i].geom1, d.contact[i].geom2)}
        for finger in out:
            if bodies == {finger, "obj"}:
                mujoco.mj_contactForce(m, d, i, force)
                out[finger] += abs(force[0])
    return out


def test_the_gripper_closes_at_its_speed_squeezes_with_its_force_and_holds_a_moving_puck():
    from ecd_robot.sim.scenes import build_scene, object_position_mw, place
    from ecd_robot.world.frames import base_to_mw
    from ecd_robot.world.tasks import TaskState, task_scene

    scene = task_scene("push-v3")
    driver = MujocoUR5eDriver(model=build_scene("push-v3"), gripper_speed=0.02)
    driver.connect()
    puck = np.array([-0.15, 0.45, 0.02])
    place(driver.model, driver.data, scene, TaskState(base_to_mw(puck), np.array([0, 0.9, 0.02])))
    driver.set_gripper(False)
    opened_at = driver.now()
    while driver.finger_opening() < desc.FINGER_TRAVEL - 1e-3:
        driver.idle()
    # Open from closed: FINGER_TRAVEL at 0.02 m/s is 2 s (plus the servo's own settling).
    assert 1.9 < driver.now() - opened_at < 2.5
    stack = ControlStack(driver, SafetyLayer())
    stack.start()
    # The pads' centre 15 mm above the puck's, the fingertips clear of the table.
    grasp = puck + np.array([0, 0, 0.035])
    stack.move_to(grasp + np.array([0, 0, 0.1]), tolerance=2e-3)
    stack.move_to(grasp, tolerance=2e-3)
    driver.set_gripper(True)
    for _ in range(1000):  # 2 s: contact after ~1 s, then the force limit
        stack.set_goal(grasp)
        stack.cycle()
    forces = finger_forces(driver)
    # The coupled fingers share the driven finger's force: half of it on each side.
    for force in forces.values():
        assert force == pytest.approx(desc.GRIPPER_FORCE / 2, rel=0.3)

    # A fast move along the pads (the direction only friction resists) carries the puck along.
    def puck_in_hand():
        held = object_position_mw(driver.model, driver.data, scene)
        return held - base_to_mw(stack.state.tcp_position)

    start = puck_in_hand()
    stack.move_to(grasp + np.array([0.0, 0.06, 0.0]), tolerance=2e-3)
    assert np.linalg.norm(puck_in_hand() - start) < 0.003


def _grasp_then_lift(
    cfg: ControlConfig,
    gripper_speed: float = 0.02,
    beside: float = 0.0,
    step: tuple[float, float, float] = (0.0, 0.0, 0.05),
):
    """Close on a resting puck (or `beside` m away from it, on nothing) and ask for the goal to
    move by `step` (a 5 cm lift) at once, every policy step: per cycle, (gripper closing, TCP z,
    puck z, TCP x, TCP y), and the stack."""
    from ecd_robot.sim.scenes import build_scene, object_position_mw, place
    from ecd_robot.world.frames import base_to_mw
    from ecd_robot.world.tasks import TaskState, task_scene

    scene = task_scene("push-v3")
    driver = MujocoUR5eDriver(model=build_scene("push-v3"), gripper_speed=gripper_speed)
    driver.connect()
    puck = np.array([-0.15, 0.45, 0.02])
    place(driver.model, driver.data, scene, TaskState(base_to_mw(puck), np.array([0, 0.9, 0.02])))
    stack = ControlStack(driver, SafetyLayer(), cfg)
    stack.start()
    stack.set_gripper(False)
    grasp = puck + np.array([0, beside, 0.035])
    stack.move_to(grasp + np.array([0, 0, 0.1]), tolerance=2e-3)
    stack.move_to(grasp, tolerance=2e-3)
    stack.hold(grasp, 2.5)  # the fingers fully open
    stack.set_gripper(True)
    trace = []
    for cycle in range(2000):  # 4 s
        if cycle % 50 == 0:  # 10 Hz, like a policy
            stack.set_goal(stack.goal + np.array(step))
        state = stack.cycle()
        puck_z = object_position_mw(driver.model, driver.data, scene)[2]
        x, y, z = state.tcp_position
        trace.append((state.gripper_closing, z, puck_z, x, y))
    return np.array(trace), grasp[2], stack


def test_a_lift_waits_until_the_gripper_holds_the_object():
    trace, grasp_z, stack = _grasp_then_lift(ControlConfig())
    closing, tcp_z, puck_z = trace[:, 0].astype(bool), trace[:, 1], trace[:, 2]
    assert closing[:100].all() and not closing[-1]  # closes (about a second), then holds
    assert tcp_z[closing].max() < grasp_z + 0.001  # no lift while the fingers still move
    assert tcp_z[-1] > grasp_z + 0.1  # then the lift goes on...
    assert puck_z[-1] - puck_z[0] > 0.1  # ...with the puck in the grasp
    rules = [(e.rule, e.action) for e in stack.safety.events if e.rule == "grasp_settle"]
    assert rules == [("grasp_settle", "hold")]

    # Without the rule the same commands lift while the fingers are still closing.
    trace, grasp_z, _ = _grasp_then_lift(ControlConfig(hold_lift_while_closing=False))
    assert trace[trace[:, 0].astype(bool), 1].max() > grasp_z + 0.02


def test_a_lift_that_also_carries_sideways_waits_whole_but_a_descent_still_centres():
    # Meta-World's hammer expert lifts and carries towards the nail in one move: holding back
    # only the rise let the hand slide along the handle while the fingers closed on it.
    trace, _, _ = _grasp_then_lift(ControlConfig(), step=(0.0, 0.02, 0.05))
    closing, xy = trace[:, 0].astype(bool), trace[:, 3:5]
    assert np.abs(xy[closing] - xy[0]).max() < 0.001  # held in every axis while closing
    assert np.linalg.norm(xy[-1] - xy[0]) > 0.05  # then it goes, with the grasp
    # A goal that descends while closing (the expert centring its hand on the way down) passes.
    trace, grasp_z, _ = _grasp_then_lift(
        ControlConfig(), gripper_speed=0.002, beside=0.1, step=(0.002, 0.0, -0.001)
    )
    closing = trace[:, 0].astype(bool)
    assert closing.all()
    assert trace[-1, 3] - trace[0, 3] > 0.05  # x moved on while the fingers closed
    assert trace[-1, 1] < grasp_z - 0.004  # and it went down (to the workspace floor, 5 cm)


def test_a_gripper_that_never_finishes_closing_holds_the_lift_only_so_long():
    # 2 mm/s on nothing: the fingers take 20 s to close; the lift goes on after max_grasp_hold.
    cfg = ControlConfig(max_grasp_hold=1.0)
    trace, grasp_z, stack = _grasp_then_lift(cfg, gripper_speed=0.002, beside=0.1)
    assert trace[:, 0].astype(bool).all()  # closing throughout the 4 s
    assert trace[400, 1] < grasp_z + 0.001 and trace[-1, 1] > grasp_z + 0.05
    actions = [e.action for e in stack.safety.events if e.rule == "grasp_settle"]
    assert actions == ["hold", "release"]


def _hammer_pitch_deg(driver) -> float:
    """How far the hammer's handle (its body y axis) points up from horizontal."""
    rotation = driver.data.xmat[driver.model.body("hammer").id].reshape(3, 3)
    return float(np.degrees(np.arcsin(rotation[2, 1])))


def _lift_the_hammer(grip_force: float | None) -> float:
    """Grasp the resting hammer 4 cm behind its origin (fingertips 1 cm below the handle's axis),
    lift it 8 cm and return how far it turned in the grip (degrees)."""
    from ecd_robot.sim.scenes import build_scene, place
    from ecd_robot.world.tasks import sample_task_state, task_scene

    scene = task_scene("hammer-v3")
    driver = MujocoUR5eDriver(model=build_scene("hammer-v3"), gripper_speed=0.02,
                              grip_force=grip_force)  # fmt: skip
    driver.connect()
    place(driver.model, driver.data, scene, sample_task_state(scene, np.random.default_rng(0)))
    driver.set_gripper(False)  # the home keyframe has it closed
    for _ in range(1500):
        driver.idle()
    stack = ControlStack(driver, SafetyLayer())
    stack.start()
    origin = driver.data.body("hammer").xpos.copy()
    grasp = origin + np.array([0.0, -0.04, 0.03])  # handle axis ~2.6 cm up; pads 4 cm below TCP
    stack.move_to(grasp + np.array([0, 0, 0.1]), tolerance=2e-3)
    stack.move_to(grasp, tolerance=2e-3)
    before = _hammer_pitch_deg(driver)
    driver.set_gripper(True)
    for _ in range(1000):  # 2 s: contact after ~1 s, then the grip force at once
        stack.set_goal(grasp)
        stack.cycle()
    stack.move_to(grasp + np.array([0, 0, 0.08]), tolerance=2e-3)
    for _ in range(250):  # hold it up for 0.5 s
        stack.cycle()
    assert driver.data.body("hammer").xpos[2] > origin[2] + 0.06  # it came up with the hand
    return abs(_hammer_pitch_deg(driver) - before)


def test_a_hammer_held_far_from_its_head_stays_put_in_a_firm_grip_and_turns_in_a_light_one():
    # 1.1 kg held 20 cm from its head: about 2 N m about the closing axis. The scene's 200 N
    # squeeze (grip_force 400 on the driven finger) holds it; the default 20 N lets it droop.
    assert _lift_the_hammer(400.0) < 3.0
    assert _lift_the_hammer(None) > 10.0


@pytest.mark.parametrize("force", [0.0, -5.0, float("nan")])
def test_a_grip_force_that_is_not_a_positive_number_is_refused(force):
    with pytest.raises(DriverError, match="grip_force"):
        MujocoUR5eDriver(grip_force=force)
