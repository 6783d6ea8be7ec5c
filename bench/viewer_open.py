"""How long `ecd view` takes to open a one-minute episode (issue 6: <= 3 s on the 2-core box).

Records a 60 s episode the way the deployment loop does (joint states and commands at 500 Hz,
policy steps with transforms, observation and action at 10 Hz, a rendered 640x480 frame at 30 Hz
from the push scene with the arm moving), then times opening it in the viewer: reading and
checking the file, building the scene, posing it at t = 0 (first frame decoded). Prints one
JSON line: file size, message count and the open time (median of --repeats).

Usage: python bench/viewer_open.py [--seconds 60] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np

from ecd_robot.config import code_commit
from ecd_robot.recording.writer import EpisodeRecorder
from ecd_robot.robot.kinematics import HOME_Q
from ecd_robot.sim.scenes import build_scene
from ecd_robot.viewer.app import RolloutViewer
from ecd_robot.world.tasks import IMAGE_HEIGHT, IMAGE_WIDTH


def record_episode(path: Path, seconds: float) -> None:
    model = build_scene("push-v3")
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, IMAGE_HEIGHT, IMAGE_WIDTH)
    frames = []
    for k in range(8):  # a few distinct frames, reused: rendering is not what is measured
        data.qpos[:6] = HOME_Q + 0.1 * np.sin(k)
        mujoco.mj_forward(model, data)
        renderer.update_scene(data, camera="scene_camera")
        frames.append(renderer.render().copy())
    renderer.close()
    recorder = EpisodeRecorder(path, {"ecd.episode": {"task": "push-v3", "robot": "ur5e-sim"}},
                               queue_size=1 << 16)  # fmt: skip
    tcp = np.eye(4)
    for i in range(round(seconds / 0.002)):
        t = i * 0.002
        q = HOME_Q + 0.1 * np.sin(t)
        recorder.joint_state(t, q, np.zeros(6), q)
        if i % 50 == 0:
            tcp[:3, 3] = (-0.13, 0.49, 0.3 + 0.05 * np.sin(t))
            recorder.step(t, {"T_base_tcp": tcp, "T_base_goal": tcp, "T_base_cam": np.eye(4),
                              "detections": [], "observation": {"obs": np.zeros(12),
                              "task": "push-v3", "status": "ok", "missing": []},
                              "action": {"action": np.zeros(4), "gripper_closed": False,
                                         "goal": tcp[:3, 3]}})  # fmt: skip
        if i % 17 == 0:  # 29.4 Hz
            recorder.camera(t, frames[(i // 17) % len(frames)], None)
        if i % 500 == 0:
            time.sleep(0.05)  # let the writer keep up, as the real-time loop does
    stats = recorder.close({"success": True, "steps": round(seconds * 10)})
    if stats.dropped:
        raise SystemExit(f"the bench's recording dropped {stats.dropped} messages")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as directory:
        path = Path(directory) / "minute.mcap"
        record_episode(path, args.seconds)
        times = []
        for _ in range(args.repeats):
            started = time.perf_counter()
            viewer = RolloutViewer([path], port=0)
            times.append(time.perf_counter() - started)
            messages = sum(len(d.messages) for d in viewer.current.episode.topics.values())
            viewer.close()
        size = path.stat().st_size
    commit = code_commit()
    print(json.dumps({"bench": "viewer_open", "commit": commit, "episode_s": args.seconds,
                      "file_mb": round(size / 1e6, 1), "messages": messages,
                      "open_s_median": round(float(np.median(times)), 2),
                      "open_s_all": [round(t, 2) for t in times]}))  # fmt: skip


if __name__ == "__main__":
    main()
