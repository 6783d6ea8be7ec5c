"""Recording Meta-World evaluation rollouts (`ecd eval --record`, `ecd train --record-eval`).

One MCAP per episode, in the same format as the UR5e's: the observation and action every step,
Meta-World's reward and success (`/env/step`), and a frame from Meta-World's "corner" camera
every FRAME_EVERY steps. There is no UR5e here, so no joint, TCP or marker channels; the viewer then
shows the camera and the plots only.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from ecd_robot.recording.topics import EPISODE_METADATA
from ecd_robot.recording.writer import EpisodeRecorder

FRAME_SIZE = (360, 480)  # height, width of the recorded frames
CAMERA = "corner"
FRAME_EVERY = 2  # env steps per frame (40 Hz of simulated time)
# Software rendering of Meta-World's scene took 106 ms a frame with shadows and reflections,
# 28 ms without (same look otherwise); frames are for seeing what happened, not for beauty.
NO_SHADOWS = (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION)


class RolloutRecorders:
    """One recorder per environment of an evaluation job, closed as each episode ends."""

    def __init__(self, job: Any, envs: list) -> None:
        directory = Path(job.record_dir)
        self.envs, self.task = envs, job.task_name
        self.recorders: dict[int, EpisodeRecorder] = {}
        self.returns = np.zeros(len(envs))
        self._renderers: dict[int, mujoco.Renderer] = {}
        for i in range(len(envs)):
            kind = "stochastic" if i < job.n_stochastic else "deterministic"
            info = {"task": job.task_name, "robot": "metaworld", "head": job.task_index,
                    "episode": i, "policy_mode": kind, "obs_layout": job.obs_layout,
                    "eval_seed": job.seed}  # fmt: skip
            path = directory / f"{job.task_name}-{kind}-{i:02d}.mcap"
            self.recorders[i] = EpisodeRecorder(path, {EPISODE_METADATA: info}, queue_size=1024)

    def _frame(self, i: int) -> np.ndarray:
        raw = self.envs[i].raw
        if i not in self._renderers:
            self._renderers[i] = mujoco.Renderer(raw.model, *FRAME_SIZE)
        renderer = self._renderers[i]
        renderer.update_scene(raw.data, camera=CAMERA)
        for flag in NO_SHADOWS:
            renderer.scene.flags[flag] = False
        return renderer.render()

    def step(self, i: int, obs: np.ndarray, action: np.ndarray, step: Any, done: bool) -> None:
        recorder = self.recorders.get(i)
        if recorder is None:
            return
        t = float(self.envs[i].raw.data.time)
        self.returns[i] += step.reward
        if self.envs[i].steps % FRAME_EVERY == 1:  # the first step's frame, then every other
            recorder.camera(t, self._frame(i), None)
        recorder.step(t, {
            "observation": {"obs": obs, "task": self.task, "status": "ok"},
            "action": {"action": action, "gripper_closed": bool(action[3] > 0)},
            "env": {"reward": step.reward, "success": step.success},
        })  # fmt: skip
        if done:
            env = self.envs[i]
            recorder.close({"success": env.episode_success, "return": self.returns[i],
                            "ended_by": "steps", "steps": env.steps})  # fmt: skip
            del self.recorders[i]
            self._renderers.pop(i).close()
