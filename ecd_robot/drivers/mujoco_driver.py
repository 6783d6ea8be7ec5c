"""A simulated UR5e that behaves like the real controller behind ur_rtde's servoJ.

Our MJCF at 2 ms physics steps. Like servoJ, each streamed target is followed with a lag of about
`lookahead_time` (a first-order filter on the target, with its velocity fed forward to the joint
servos so the filter, not the servo, sets the lag). Like the controller, it protective-stops on a
collision (an arm link touching anything, or a contact force above the limit), on a position
deviation (the arm held far from its servo target) and on a target it
cannot follow (one that needs more than the joints' speed limit); a protective stop holds
the arm and refuses commands until `clear_protective_stop` is called, which is a person's action.

`FaultInjection` reproduces what goes wrong on a real network and host: latency spikes (the
controller keeps running on the last target meanwhile), dropped cycles, a frozen state stream
and a disconnect, so every safety path can be exercised in tests.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from ecd_robot.drivers.base import (
    DriverError,
    ProtectiveStopError,
    RobotState,
    ServoSettings,
    check_joint_target,
)
from ecd_robot.robot import ur5e_description as desc
from ecd_robot.robot.kinematics import HOME_Q, load_mujoco_model
from ecd_robot.robot.trajectory import JointTrajectory, TrajectoryLimits

# Bodies whose contacts are a collision whatever the force (the gripper may touch objects).
ARM_BODIES = ("base", *desc.LINK_NAMES)
# The fingers count as stalled on an object (a 2F-85's "object detected") once they are this
# far behind their target and slower than this: the target then jumps to full overtravel.
GRIP_STALL_LAG = 0.002  # m
GRIP_STALL_SPEED = 0.002  # m/s
GRIPPER_BODIES = ("gripper", "finger_left", "finger_right")


@dataclass
class FaultInjection:
    """Faults keyed by servo cycle index (the n-th `servo_joint` call, from 0)."""

    latency_spikes: dict[int, float] = field(default_factory=dict)  # cycle -> extra seconds
    dropped_cycles: set[int] = field(default_factory=set)  # commands lost on the way
    freeze_state: tuple[int, int] | None = None  # [first, last] cycles serving a stale state
    disconnect_at: int | None = None  # from this cycle on the link is gone


@dataclass(frozen=True)
class DriverSnapshot:
    """What `MujocoUR5eDriver.restore` needs to put a simulated robot back exactly."""

    physics: np.ndarray  # MuJoCo's integration state
    servo_q: np.ndarray
    servo_qd: np.ndarray
    last_command: np.ndarray
    finger_target: float
    finger_goal: float
    gripper_closed: bool


def _index(addresses: Iterable[int]) -> slice | np.ndarray:
    """Model addresses as a slice where they are contiguous and ascending, else an array."""
    values = [int(a) for a in addresses]
    if values == list(range(values[0], values[0] + len(values))):
        return slice(values[0], values[0] + len(values))
    return np.array(values)


class MujocoUR5eDriver:
    """`RobotDriver` on our MuJoCo UR5e (or any scene containing it under the same names)."""

    def __init__(
        self,
        settings: ServoSettings | None = None,
        *,
        model: mujoco.MjModel | None = None,
        faults: FaultInjection | None = None,
        max_contact_force: float = 150.0,  # N, a UR-like default collision-detection force
        max_deviation: float = 0.25,  # rad servo target vs joint before the controller stops
        realtime: bool = False,
        scene: Path | None = None,
        gripper_speed: float = 0.04,  # m/s of each finger's target (a 2F-85 spans 0.01-0.075)
        grip_force: float | None = None,  # N on the driven finger; None: desc.GRIPPER_FORCE
        command_latency: float = 0.0,  # s every command takes to reach the arm (whole periods)
    ) -> None:
        settings = settings if settings is not None else ServoSettings()
        self.settings = settings
        self.model = model if model is not None else load_mujoco_model(scene or desc.SCENE_PATH)
        self.data = mujoco.MjData(self.model)
        self.faults = faults or FaultInjection()
        self.max_contact_force = max_contact_force
        self.max_deviation = max_deviation
        self.realtime = realtime
        if gripper_speed <= 0:
            raise DriverError(f"gripper_speed must be positive, got {gripper_speed} m/s")
        # The gripper's own controller: the finger target moves at `gripper_speed` toward open
        # (FINGER_TRAVEL) or past closed (the actuator's lower ctrl limit); once an object stalls
        # the fingers it jumps there, and the force limit, `grip_force`, takes over. The force
        # is written into `model` (its gripper actuator), so every driver on a model shares it.
        self.gripper_speed = gripper_speed
        grip_force = desc.GRIPPER_FORCE if grip_force is None else float(grip_force)
        if not np.isfinite(grip_force) or grip_force <= 0:
            raise DriverError(f"grip_force must be a positive number of newtons, got {grip_force}")
        substeps = settings.period / self.model.opt.timestep
        if abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
            raise DriverError(
                f"servo period {settings.period} s is not a multiple of the physics step "
                f"{self.model.opt.timestep} s"
            )
        self._substeps = round(substeps)
        if not (math.isfinite(command_latency) and command_latency >= 0):
            raise DriverError(f"command_latency must be >= 0 s, got {command_latency}")
        # Commands in flight: each reaches the servo this many periods after it was sent.
        self._latency_periods = round(command_latency / settings.period)
        self._in_flight: deque[np.ndarray] = deque()
        m = self.model
        # The arm's addresses, read and written every servo period: slices where they are
        # contiguous (they are in every generated scene; a slice is a view, no gather).
        self._qadr = _index(m.joint(n).qposadr[0] for n in desc.JOINT_NAMES)
        self._dadr = _index(m.joint(n).dofadr[0] for n in desc.JOINT_NAMES)
        self._act = _index(m.actuator(n).id for n in desc.ACTUATOR_NAMES)
        self._gripper_act = m.actuator("gripper").id
        # The driven finger's addresses: the stall check reads them every servo period.
        self._finger_qadr = m.joint(desc.FINGER_JOINTS[0]).qposadr[0]
        self._finger_dof = m.joint(desc.FINGER_JOINTS[0]).dofadr[0]
        # The grip force is a setting of the gripper, as on a 2F-85: the force limit, and a
        # position gain that the overtravel saturates (a position actuator: bias = -kp q).
        kp = desc.grip_servo_gain(grip_force)
        m.actuator_forcerange[self._gripper_act] = (-grip_force, grip_force)
        m.actuator_gainprm[self._gripper_act, 0] = kp
        m.actuator_biasprm[self._gripper_act, 1] = -kp
        self._tcp = m.site("tcp").id
        # Velocity feed-forward through the position servos: ctrl = q + (kv / kp) qd_target.
        self._ff = np.array(desc.SERVO_KV) / np.array(desc.SERVO_KP)
        # Per geom: is it on the arm, on the robot (arm or gripper)? For the contact scan.
        arm = [m.body(n).id for n in ARM_BODIES]
        self._geom_is_arm = np.isin(m.geom_bodyid, arm)
        self._geom_is_robot = np.isin(m.geom_bodyid, arm + [m.body(n).id for n in GRIPPER_BODIES])
        self._pair_names: dict[tuple[int, int], str] = {}
        self._joint_speed_limit = np.array(desc.JOINT_VELOCITY_LIMIT)
        self.connected = False
        self.protective_stop = False
        self.protective_stop_reason = ""
        self.cycle = 0
        self._gripper_closed = False
        self._finger_goal = self._finger_target = desc.FINGER_TRAVEL
        self._frozen: RobotState | None = None
        self._tool_force = np.zeros(3)  # the net contact force on the gripper, last period
        self._reset_servo(HOME_Q)

    # -- lifecycle -------------------------------------------------------------------------------
    def connect(self) -> None:
        """Start at the model's `home` keyframe (or HOME_Q), servos holding it. Refused while a
        protective stop is latched, as the real controller refuses."""
        if self.protective_stop:
            raise ProtectiveStopError(
                f"the robot is protective-stopped ({self.protective_stop_reason}); clear it "
                "deliberately (clear_protective_stop) before connecting"
            )
        key = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_KEY, "home")
        if key >= 0:
            mujoco.mj_resetDataKeyframe(self.model, self.data, key)
        else:
            mujoco.mj_resetData(self.model, self.data)
            self.data.qpos[self._qadr] = HOME_Q
        mujoco.mj_forward(self.model, self.data)
        self._reset_servo(self.data.qpos[self._qadr].copy())
        self.connected, self.cycle, self._frozen = True, 0, None
        self._finger_target = float(self.data.ctrl[self._gripper_act])
        self._gripper_closed = self._finger_target < desc.FINGER_TRAVEL / 2
        self._finger_goal = (
            self._finger_closed_target() if self._gripper_closed else (desc.FINGER_TRAVEL)
        )
        self._wall_start = time.monotonic() - self.data.time

    def snapshot(self) -> DriverSnapshot:
        """The simulated robot as it is now (physics, servo filter, gripper controller), for
        `restore`: an environment resets to a saved start instead of driving there again."""
        kind = mujoco.mjtState.mjSTATE_INTEGRATION
        physics = np.empty(mujoco.mj_stateSize(self.model, kind))
        mujoco.mj_getState(self.model, self.data, physics, kind)
        return DriverSnapshot(
            physics, self._servo_q.copy(), self._servo_qd.copy(), self._last_command.copy(),
            self._finger_target, self._finger_goal, self._gripper_closed,
        )  # fmt: skip

    def restore(self, snap: DriverSnapshot) -> None:
        """Back to a `snapshot` of a driver on the same model: connected, no protective stop
        (simulation only; a real arm gets there by moving)."""
        kind = mujoco.mjtState.mjSTATE_INTEGRATION
        mujoco.mj_setState(self.model, self.data, snap.physics, kind)
        mujoco.mj_forward(self.model, self.data)
        self._servo_q, self._servo_qd = snap.servo_q.copy(), snap.servo_qd.copy()
        self._last_command, self._in_flight = snap.last_command.copy(), deque()
        self._finger_target, self._finger_goal = snap.finger_target, snap.finger_goal
        self._gripper_closed = snap.gripper_closed
        self.protective_stop, self.protective_stop_reason = False, ""
        self.connected, self.cycle, self._frozen = True, 0, None
        self._tool_force = np.zeros(3)
        self._wall_start = time.monotonic() - self.data.time

    def disconnect(self) -> None:
        self.stop()
        self.connected = False

    def __enter__(self) -> MujocoUR5eDriver:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self.disconnect()

    def _require_link(self) -> None:
        if not self.connected:
            raise DriverError("the simulated UR5e is not connected; call connect() first")
        if self.faults.disconnect_at is not None and self.cycle >= self.faults.disconnect_at:
            self.connected = False
            raise DriverError(f"lost the connection to the robot at cycle {self.cycle} (injected)")

    # -- state -----------------------------------------------------------------------------------
    def now(self) -> float:
        return float(self.data.time)

    def _state(self) -> RobotState:
        pose = np.eye(4)
        pose[:3, :3] = self.data.site_xmat[self._tcp].reshape(3, 3)
        pose[:3, 3] = self.data.site_xpos[self._tcp]
        return RobotState(
            timestamp=float(self.data.time),
            q=self.data.qpos[self._qadr].copy(),
            qd=self.data.qvel[self._dadr].copy(),
            tcp_pose=pose,
            gripper_closed=self._gripper_closed,
            gripper_closing=self._gripper_closed and not self._grip_settled(),
            protective_stop=self.protective_stop,
            tcp_force=self._tool_force.copy(),
            extra={"protective_stop_reason": self.protective_stop_reason},
        )

    def read_state(self) -> RobotState:
        self._require_link()
        frozen = self.faults.freeze_state
        if frozen is not None and frozen[0] <= self.cycle <= frozen[1]:
            if self._frozen is None:
                self._frozen = self._state()
            return self._frozen
        self._frozen = None
        return self._state()

    # -- commands --------------------------------------------------------------------------------
    def servo_joint(self, q: np.ndarray) -> None:
        """Stream one target; the simulation advances one servo period."""
        q = check_joint_target(q)
        self._require_link()
        if self.protective_stop:
            raise ProtectiveStopError(
                f"the robot is protective-stopped ({self.protective_stop_reason}); clear it "
                "deliberately (clear_protective_stop) before streaming again"
            )
        cycle, self.cycle = self.cycle, self.cycle + 1
        spike = self.faults.latency_spikes.get(cycle, 0.0)
        if spike > 0:  # the controller keeps servoing the previous target meanwhile
            self._advance(max(1, round(spike / self.settings.period)))
        if self._latency_periods == 0:  # the usual case, every servo cycle: no queue
            if cycle not in self.faults.dropped_cycles:
                self._last_command = q
        else:
            if cycle not in self.faults.dropped_cycles:
                self._in_flight.append(q)
            if len(self._in_flight) > self._latency_periods:
                self._last_command = self._in_flight.popleft()
        self._advance(1)

    def idle(self) -> None:
        """One servo period without a new target (the controller holds the last one)."""
        self._require_link()
        self._advance(1)

    def _reset_servo(self, q: np.ndarray) -> None:
        self._in_flight = deque()  # a stop or a reset discards what was still on its way
        self._last_command = np.array(q, dtype=float)
        self._servo_q = np.array(q, dtype=float)
        self._servo_qd = np.zeros(6)

    def _advance(self, periods: int) -> None:
        alpha = 1.0 - math.exp(-self.settings.period / self.settings.lookahead_time)
        for _ in range(periods):
            if not self.protective_stop:
                previous = self._servo_q.copy()
                self._servo_q += alpha * (self._last_command - self._servo_q)
                self._servo_qd = (self._servo_q - previous) / self.settings.period
                speed = float(np.abs(self._servo_qd / self._joint_speed_limit).max())
                if speed > 1.0:  # a target the arm cannot follow: the controller's own stop
                    self._trip(f"target needs {speed:.1f}x the joint speed limit")
            self.data.ctrl[self._act] = self._servo_q + self._ff * self._servo_qd
            step = self.gripper_speed * self.settings.period
            self._finger_target += min(max(self._finger_goal - self._finger_target, -step), step)
            if self._gripper_closed and self._fingers_stalled():
                self._finger_target = self._finger_goal
            self.data.ctrl[self._gripper_act] = self._finger_target
            for _ in range(self._substeps):
                mujoco.mj_step(self.model, self.data)
            self._check_collision()  # the force reading goes on while stopped, as a sensor's
            if not self.protective_stop:
                self._check_deviation()
        if self.realtime:
            lag = self.data.time - (time.monotonic() - self._wall_start)
            if lag > 0:
                time.sleep(lag)

    def _check_collision(self) -> None:
        """An arm link touching anything, or a net external force on the gripper above the
        limit: the controller's protective stop. Keeps the force for the state's tcp_force."""
        net, pressing, arm = self.contact_scan()
        self._tool_force = net  # what the controller's force estimate reports (actual_TCP_force)
        if self.protective_stop:
            return
        if arm is not None:
            self._trip(f"arm collision (contact {self._contact_names(arm)})")
        elif pressing is not None and np.linalg.norm(net) > self.max_contact_force:
            where = self._contact_names(pressing)
            self._trip(f"contact force {np.linalg.norm(net):.0f} N at {where}")

    def contact_scan(self) -> tuple[np.ndarray, int | None, int | None]:
        """(net external force on the gripper in N, the index of its first contact, the index
        of an arm link's first contact) at this physics step, or None for either. Net, like the
        controller's estimate of the external wrench: a grasp's squeeze is internal and
        cancels; pressing on the table does not (and spreads over several contacts, none of
        which alone need exceed the limit). Indices, named (`_contact_names`) only when a stop
        needs the names: the scan runs every servo period."""
        net = np.zeros(3)
        n = self.data.ncon
        if n == 0:
            return net, None, None
        contacts = self.data.contact  # per-contact arrays, scanned at once (every servo period)
        geom1, geom2 = contacts.geom1, contacts.geom2
        robot2 = self._geom_is_robot[geom2]
        touching = (self._geom_is_robot[geom1] | robot2) & (contacts.dist <= 0)
        if not touching.any():
            return net, None, None
        arm = np.flatnonzero(touching & (self._geom_is_arm[geom1] | self._geom_is_arm[geom2]))
        pressing = np.flatnonzero(touching[: arm[0] if arm.size else n])
        force, frames = np.zeros(6), contacts.frame
        for i in pressing.tolist():
            mujoco.mj_contactForce(self.model, self.data, i, force)
            # mj_contactForce is in the contact frame (rows of `frame`), acting on geom2.
            on_geom2 = frames[i].reshape(3, 3).T @ force[:3]
            net += on_geom2 if robot2[i] else -on_geom2
        first = int(pressing[0]) if pressing.size else None
        return net, first, int(arm[0]) if arm.size else None

    def _check_deviation(self) -> None:
        """The arm far from where its servo wants it (blocked, overloaded): protective stop."""
        deviation = float(np.abs(self._servo_q - self.data.qpos[self._qadr]).max())
        if deviation > self.max_deviation:
            self._trip(f"position deviation {deviation:.3f} rad (blocked or overloaded)")

    def _contact_names(self, index: int) -> str:
        """ "body / body" of contact `index`, with the geoms' names where they have one (which
        shelf board)."""
        pair = int(self.data.contact.geom1[index]), int(self.data.contact.geom2[index])
        if pair not in self._pair_names:  # asked every servo period a finger touches something
            names = []
            for g in pair:
                body = self.model.body(self.model.geom_bodyid[g]).name
                geom = self.model.geom(g).name
                names.append(f"{body} ({geom})" if geom else body)
            self._pair_names[pair] = " / ".join(names)
        return self._pair_names[pair]

    def _trip(self, reason: str) -> None:
        """Protective stop: hold where the arm is now, refuse commands until cleared."""
        self.protective_stop, self.protective_stop_reason = True, reason
        self._servo_q = self.data.qpos[self._qadr].copy()
        self._servo_qd = np.zeros(6)
        self._last_command = self._servo_q.copy()

    def clear_protective_stop(self) -> None:
        """The person's action (the dashboard's unlockProtectiveStop); never called by ecd."""
        self.protective_stop, self.protective_stop_reason = False, ""
        self._reset_servo(self.data.qpos[self._qadr].copy())

    def move_home(self, q_home: np.ndarray = HOME_Q) -> None:
        """A planned joint move (like moveJ): a slow ruckig trajectory streamed to the servo."""
        q_home = check_joint_target(q_home)
        self._require_link()
        limits = TrajectoryLimits(max_velocity=0.5, max_acceleration=0.5, max_jerk=5.0)
        trajectory = JointTrajectory(self.data.qpos[self._qadr].copy(), self.now(), limits)
        trajectory.set_target(q_home, self.now())
        while True:
            sample = trajectory.sample(self.now() + self.settings.period)
            self.servo_joint(sample.position)
            if sample.finished and np.abs(self.data.qpos[self._qadr] - q_home).max() < 1e-3:
                return
            if self.now() > trajectory.end_time + 5.0:
                raise DriverError("move_home did not settle within 5 s of the planned duration")

    def set_gripper(self, closed: bool) -> None:
        self._require_link()
        self._gripper_closed = bool(closed)
        self._finger_goal = self._finger_closed_target() if closed else desc.FINGER_TRAVEL

    def _finger_closed_target(self) -> float:
        return float(self.model.actuator_ctrlrange[self._gripper_act, 0])

    def _fingers_stalled(self) -> bool:
        """The fingers held up by an object: behind their target and no longer moving."""
        behind = self.finger_opening() - self._finger_target > GRIP_STALL_LAG
        speed = abs(float(self.data.qvel[self._finger_dof]))
        return behind and speed < GRIP_STALL_SPEED

    def _grip_settled(self) -> bool:
        """Closing is over: the target has reached its end (shut, or full force on an object
        after a stall) and the fingers have stopped, as a 2F-85 reports "object detected"."""
        at_rest = abs(float(self.data.qvel[self._finger_dof])) < GRIP_STALL_SPEED
        return self._finger_target == self._finger_goal and at_rest

    def finger_opening(self) -> float:
        """The driven finger's opening (m, 0 = closed): what a gripper reports as its position."""
        return float(self.data.qpos[self._finger_qadr])

    def stop(self) -> None:
        """Like servoStop: hold the current position with zero velocity."""
        if self.connected:
            self._reset_servo(self.data.qpos[self._qadr].copy())
            self._last_command = self._servo_q.copy()
