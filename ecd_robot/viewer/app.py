"""`ecd view`: recorded episodes (MCAP) and training runs in a Viser web viewer.

Paths may be recordings, directories of them, or training run directories (their metrics.jsonl
gives per-task success curves, like the paper's Fig. 5; recordings below them are listed too).
The page has an episode picker, a timeline (slider, play/pause, speed), the 3-D scene, the
camera's frame, plots of the actions and the safety events with jump-to-time.
"""

from __future__ import annotations

import errno
import math
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser
import viser.uplot as uplot
from scipy.spatial.transform import Rotation

from ecd_robot.errors import ConfigError, EcdError
from ecd_robot.recording import topics as T
from ecd_robot.recording.reader import Episode, RecordingError, load_episode
from ecd_robot.viewer.scene import EpisodeScene


def _matrix(translation, rotation) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_quat([rotation.x, rotation.y, rotation.z, rotation.w]).as_matrix()
    pose[:3, 3] = translation.x, translation.y, translation.z
    return pose


@dataclass
class RecordedEpisode:
    """An episode as the viewer steps through it: per policy step, what was seen and done."""

    path: Path
    episode: Episode
    step_times: np.ndarray
    joint_times: np.ndarray
    joints: np.ndarray

    @staticmethod
    def load(path: Path) -> RecordedEpisode:
        episode = load_episode(path)
        step_times, _ = episode.observations()
        joint_times, joints = episode.joint_positions()
        return RecordedEpisode(path, episode, step_times, joint_times, joints)

    @property
    def task(self) -> str:
        return str(self.episode.episode_info.get("task", ""))

    @property
    def is_metaworld(self) -> bool:
        return self.episode.episode_info.get("robot") == "metaworld"

    @property
    def duration(self) -> float:
        ends = [t[-1] for t in (self.step_times, self.joint_times) if len(t)]
        return float(max(ends, default=0.0))

    def step_index(self, t: float) -> int:
        """The last policy step at or before t."""
        return max(0, int(np.searchsorted(self.step_times, t, side="right")) - 1)

    def joints_at(self, t: float) -> np.ndarray | None:
        if not len(self.joint_times):
            return None
        i = min(len(self.joints) - 1, int(np.searchsorted(self.joint_times, t)))
        return self.joints[i]

    def step_at(self, index: int) -> dict:
        topics = self.episode.topics
        step: dict = {"markers": {}}
        for topic, key in ((T.OBSERVATION, "observation"), (T.ACTION, "action")):
            data = topics.get(topic)
            if data is not None and index < len(data.messages):
                step[key] = data.messages[index]
        if "observation" in step:
            step["obs"] = np.array(step["observation"]["obs"])
        if "action" in step:
            step["goal"] = np.array(step["action"].get("goal", np.zeros(3)))
            step["gripper_closed"] = bool(step["action"]["gripper_closed"])
        tcp = topics.get(T.TCP_POSE)
        if tcp is not None and index < len(tcp.messages):
            position = tcp.messages[index].pose.position
            step["tcp"] = np.array([position.x, position.y, position.z])
        tf = topics.get(T.TF)
        if tf is not None and index < len(tf.messages):
            for transform in tf.messages[index].transforms:
                pose = _matrix(transform.translation, transform.rotation)
                if transform.child_frame_id.startswith("marker_"):
                    step["markers"][int(transform.child_frame_id[7:])] = pose
                elif transform.child_frame_id == T.CAMERA_FRAME:
                    step["T_base_cam"] = pose
        return step

    def camera_fov(self) -> float:
        calibration = self.episode.topics.get(T.CALIBRATION)
        if calibration is None or not calibration.messages:
            return math.radians(40.0)
        message = calibration.messages[0]
        return 2 * math.atan(message.height / 2 / message.K[4])


NO_EVENT = "(pick one to jump to it)"
COLORS = ("#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4", "#f032e6",
          "#bfef45", "#469990", "#9a6324")  # fmt: skip


def _line_plot(server: viser.ViserServer, x: np.ndarray, ys: dict[str, np.ndarray], title: str):
    """x against named series, plain numbers on the x axis (not uPlot's default dates)."""
    series = [uplot.Series(label="x")] + [
        uplot.Series(label=name, stroke=COLORS[i % len(COLORS)], width=1.5)
        for i, name in enumerate(ys)
    ]
    return server.gui.add_uplot(
        (np.asarray(x, float), *(np.asarray(y, float) for y in ys.values())), tuple(series),
        title=title, scales={"x": uplot.Scale(time=False)}, aspect=1.5,
    )  # fmt: skip


def find_sources(paths: list[Path]) -> tuple[list[Path], list[Path]]:
    """(recordings, training run directories) under the given paths, refusing unknown ones."""
    from ecd_robot.policy import POLICY_FILE, resolve_policy

    recordings, runs = [], []
    for path in paths:
        if not path.exists() or path.name == POLICY_FILE:
            # A policy however it is named (policy.pt, released name): its run or folder.
            try:
                path = resolve_policy(path).parent
            except EcdError:
                raise ConfigError(f"no such file or directory: {path}") from None
        if path.is_file():
            if path.suffix != ".mcap":
                raise ConfigError(f"{path} is not a recording (.mcap) or a directory")
            recordings.append(path)
            continue
        if (path / "metrics.jsonl").is_file():
            runs.append(path)
        recordings += sorted(path.rglob("*.mcap"))
    if not recordings and not runs:
        raise ConfigError(f"no recordings (.mcap) or training runs (metrics.jsonl) in {paths}")
    return recordings, runs


def success_curves(run: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Per-task success over training steps from a run's metrics.jsonl (names: config.json).
    A damaged file is refused by name (CheckpointError), as `ecd summary` refuses it."""
    from ecd_robot.continual.run_dir import RunDir

    record = RunDir(run)
    tasks = record.read_record().get("tasks", []) if record.config_path.is_file() else []
    metrics = record.read_metrics()
    steps = [row["step"] for row in metrics if "success" in row]
    rows = [row["success"] for row in metrics if "success" in row]
    if not rows:
        return np.zeros(0), {}
    success = np.array(rows, float)
    names = (
        tasks if len(tasks) == success.shape[1] else [f"task {i}" for i in range(success.shape[1])]
    )
    return np.array(steps, float), {name: success[:, i] for i, name in enumerate(names)}


PORT_ATTEMPTS = 50  # a taken port moves the viewer to the next one, this many times
SERVER_START_S = 10.0  # viser binds in a thread; past this it is reported, not waited for


def free_port(host: str, port: int, attempts: int = PORT_ATTEMPTS) -> int:
    """The first port from `port` on that `host` can listen on (0: one the system picks).

    Probed here because viser, given a port it cannot use, tries the next 1000 and then waits
    forever for a server that never started (an address this machine does not have), or its
    thread dies and leaves the caller waiting (a port past 65535)."""
    if not 0 <= port <= 65535:
        raise ConfigError(f"--port must be in 0..65535, got {port}")
    try:
        family = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)[0][0]
    except (socket.gaierror, UnicodeError) as exc:
        raise ConfigError(f"cannot listen on host {host!r}: {exc}") from None
    last: OSError | None = None
    for candidate in [0] if port == 0 else range(port, min(port + attempts, 65536)):
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind((host, candidate))
                return candidate if candidate else probe.getsockname()[1]
            except OSError as exc:
                if exc.errno != errno.EADDRINUSE:  # not a taken port: no other port helps
                    raise ConfigError(
                        f"cannot listen on {host}:{candidate}: {exc.strerror}"
                    ) from None
                last = exc
    raise ConfigError(f"ports {port}..{candidate} on {host} are all taken ({last.strerror})")


def start_server(host: str, port: int, timeout_s: float = SERVER_START_S) -> viser.ViserServer:
    """A viser server on `host` at the first free port from `port`, or a ConfigError within
    `timeout_s` (the start runs in a daemon thread, so a server that never comes up cannot
    hold the command: Ctrl-C and the timeout both end it)."""
    chosen = free_port(host, port)
    started: dict[str, object] = {}

    def start() -> None:
        try:
            started["server"] = viser.ViserServer(host=host, port=chosen, verbose=False)
        except Exception as exc:  # reported to the caller below, in one line
            started["error"] = exc

    worker = threading.Thread(target=start, name="viewer-start", daemon=True)
    worker.start()
    worker.join(timeout_s)
    if "server" in started:
        return started["server"]  # type: ignore[return-value]
    if "error" in started:
        raise ConfigError(f"the viewer could not serve on {host}:{chosen}: {started['error']}")
    raise ConfigError(f"the viewer's server did not start on {host}:{chosen} within {timeout_s} s")


class RolloutViewer:
    def __init__(self, paths: list[Path], host: str = "127.0.0.1", port: int = 8080) -> None:
        self.recordings, self.runs = find_sources(paths)
        self.server = start_server(host, port)
        # Start looking at the workspace from the camera's side, a little above it.
        self.server.initial_camera.position = (0.6, 1.4, 0.9)
        self.server.initial_camera.look_at = (-0.15, 0.4, 0.1)
        self.port = self.server.get_port()
        self.problems: dict[str, list[str]] = {}
        self.current: RecordedEpisode | None = None
        self.scene: EpisodeScene | None = None
        self._lock = threading.RLock()
        self._opening, self._events = False, []  # setting a slider from here calls its on_update
        self._event_labels: list[str] = []
        self._build_gui()
        for run in self.runs:
            self._add_run(run)
        if self.recordings:
            self.open(self.recordings[0])
        self._playing = threading.Event()
        self._stop = threading.Event()
        self._player = threading.Thread(target=self._play, name="viewer-player", daemon=True)
        self._player.start()

    # -- GUI ---------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        # A browser can send any value (and any option list) for a dropdown: viser does not
        # check them. Only what is listed here ever reaches the file system.
        self._served = {str(p): p for p in self.recordings}
        names = list(self._served) or ["(no recordings)"]
        self.picker = gui.add_dropdown("episode", names, initial_value=names[0])
        self.picker.on_update(lambda _: self._pick(self.picker.value))
        self.time = gui.add_slider("time (s)", 0.0, 1.0, 0.01, 0.0)
        self.time.on_update(lambda _: self.show(self.time.value))
        self.play = gui.add_checkbox("playing", False)
        self.play.on_update(lambda _: self._set_playing(self.play.value))
        self.speed = gui.add_slider("speed", 0.25, 4.0, 0.25, 1.0)
        self.summary = gui.add_markdown("")
        self.events = gui.add_dropdown("safety events", [NO_EVENT])
        self.events.on_update(lambda _: self._jump_to_event())
        self.image = gui.add_image(np.zeros((48, 64, 3), np.uint8), label="camera")
        self.plot_folder = gui.add_folder("actions")
        self._actions_plot = None

    def _add_run(self, run: Path) -> None:
        try:
            steps, curves = success_curves(run)
        except EcdError as exc:  # a torn run: listed with its problem, the rest still served
            self.problems[str(run)] = [str(exc)]
            return
        if not len(steps) or not curves:
            self.problems[str(run)] = ["metrics.jsonl has no success rows"]
            return
        with self.server.gui.add_folder(f"training: {run.name}"):
            _line_plot(self.server, steps, curves, "success per task over training steps")

    # -- episodes and time ---------------------------------------------------------------------
    def _pick(self, name: str) -> None:
        """The picker's choice, accepted only if it names a served recording. The reply to
        anything else is the same whether or not such a file exists."""
        path = self._served.get(name)
        if path is None:
            self.summary.content = "**refused**: not one of the recordings this viewer serves"
            if self.current is not None:
                self.picker.value = str(self.current.path)  # back to what is shown
            return
        if self.current is None or path != self.current.path:
            self.open(path)

    def open(self, path: Path) -> None:
        with self._lock:
            try:
                episode = RecordedEpisode.load(path)
            except RecordingError as exc:
                self.problems[str(path)] = [str(exc)]
                self.summary.content = f"**{path.name}**: cannot open: {exc}"
                return
            self.problems[str(path)] = list(episode.episode.problems)
            if episode.is_metaworld:  # Meta-World's arm: no UR5e scene, camera and plots only
                self.server.scene.reset()
                self.scene = None
            elif self.scene is None or self.scene.task != episode.task:
                self.server.scene.reset()
                self.scene = EpisodeScene(self.server, episode.task)
            self.current = episode
            self.time.max = max(episode.duration, 0.01)
            self.time.value = 0.0
            outcome, info = episode.episode.outcome, episode.episode.episode_info
            lines = [
                f"**{path.name}**: {info.get('task', '?')}, {info.get('robot', '?')}, "
                f"policy {info.get('policy', '?')}",
                f"outcome: {outcome.get('ended_by', 'unknown')}, success "
                f"{outcome.get('success', '?')}, {outcome.get('steps', '?')} steps",
            ]
            lines += [f"- {p}" for p in episode.episode.problems]
            if episode.episode.image_count == 0:
                lines.append("- this recording has no images")
            if episode.is_metaworld:
                lines.append("- a Meta-World rollout: its camera and plots (no UR5e scene)")
            self.summary.content = "\n\n".join(lines)
            events = episode.episode.events()
            self._events = events
            self._event_labels = [f"{e['time']:.2f} s {e['rule']} {e['action']}" for e in events]
            self.events.options = self._event_labels or ["(none)"]
            self._plot_actions(episode)
        self.show(0.0)

    def _plot_actions(self, episode: RecordedEpisode) -> None:
        if self._actions_plot is not None:
            self._actions_plot.remove()
        times, actions = episode.episode.actions()
        if not len(times):
            self._actions_plot = None
            return
        series = dict(zip(("dx", "dy", "dz", "grip"), actions.T, strict=True))
        env_times, reward, success = episode.episode.env_steps()
        if len(env_times) == len(times):  # Meta-World rollouts: reward and success too
            series |= {"reward / 10": reward / 10, "success": success.astype(float)}
        with self.plot_folder:
            self._actions_plot = _line_plot(self.server, times, series, "policy actions (s)")

    def show(self, t: float) -> None:
        """Pose everything as it was at time t of the current episode (clamped to it: the
        slider's value comes from the browser)."""
        with self._lock:
            episode, scene = self.current, self.scene
            if episode is None or not math.isfinite(t):
                return
            t = min(max(t, 0.0), episode.duration)
            index = episode.step_index(t)
            if scene is None:  # a Meta-World rollout: its frame only
                if index < episode.episode.image_count:
                    self.image.image = episode.episode.image(index)[::2, ::2]
                return
            step = episode.step_at(index) if len(episode.step_times) else {"markers": {}}
            with self.server.atomic():
                q = episode.joints_at(t)
                if q is not None:
                    scene.show_robot(q, step.get("gripper_closed", False))
                scene.show_step(step)
                if step.get("T_base_cam") is not None:
                    image = (
                        episode.episode.image(index)
                        if index < episode.episode.image_count
                        else None
                    )
                    scene.show_camera(step["T_base_cam"], image, episode.camera_fov())
                    if image is not None:
                        self.image.image = image[::4, ::4]

    def _jump_to_event(self) -> None:
        if self._opening:
            return
        for event, label in zip(self._events, self._event_labels, strict=False):
            if label == self.events.value:
                self.time.value = min(self.time.max, event["time"])

    def _set_playing(self, playing: bool) -> None:
        (self._playing.set if playing else self._playing.clear)()

    def _play(self) -> None:
        frame = 1 / 20
        while not self._stop.is_set():
            if not self._playing.wait(timeout=0.2):
                continue
            time.sleep(frame)
            if self.current is None:
                continue
            speed = self.speed.value
            speed = min(max(speed, 0.25), 4.0) if math.isfinite(speed) else 1.0
            t = self.time.value + frame * speed
            if t > self.time.max:
                t, self.play.value = self.time.max, False
                self._playing.clear()
            self.time.value = t  # its on_update poses the scene

    def close(self) -> None:
        self._stop.set()
        self.server.stop()
