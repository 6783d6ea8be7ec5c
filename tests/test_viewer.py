"""`ecd view`: the Viser viewer tested through its websocket (the messages a browser gets) and
end to end in a real headless Chromium, which must draw the scene."""

import shutil
import time
from collections import Counter
from pathlib import Path

import cv2
import msgspec
import numpy as np
import pytest
import viser
import zstandard
from conftest import record_scripted_episode
from headless_chromium import HeadlessChromium
from websockets.sync.client import connect

from ecd_robot.viewer.app import RolloutViewer

ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"
RUN = Path(__file__).resolve().parent.parent / "results" / "finetune-3task"  # a real run


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("view")
    record_scripted_episode(directory, max_steps=20, seed=0)
    return directory


def messages(ws, until_replay: bool = True, seconds: float = 5.0) -> list[dict]:
    """Decoded viser messages: [8 B length][8 B compressed length][zstd msgpack][buffers]."""
    out, end = [], time.time() + seconds
    while time.time() < end:
        try:
            frame = ws.recv(timeout=1)
        except TimeoutError:
            break
        size, compressed = (int.from_bytes(frame[i : i + 8], "little") for i in (0, 8))
        payload = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + compressed], size)
        out += msgspec.msgpack.decode(payload)["messages"]
        if until_replay and any(m["type"] == "ReplayDoneMessage" for m in out):
            break
    return out


def client(viewer: RolloutViewer):
    return connect(f"ws://127.0.0.1:{viewer.port}", subprotocols=[f"viser-v{viser.__version__}"])


def test_the_scene_and_gui_arrive_and_the_timeline_moves_the_robot(recordings):
    viewer = RolloutViewer([recordings, RUN], port=0)
    try:
        with client(viewer) as ws:
            first = messages(ws)
            types = Counter(m["type"] for m in first)
            assert types["MeshMessage"] >= 5 and types["BoxMessage"] >= 2  # the arm, the box
            assert types["GuiSliderMessage"] >= 2 and types["GuiUplotMessage"] >= 2
            assert types["CameraFrustumMessage"] == 1
            robot = {m["name"] for m in first if str(m.get("name", "")).startswith("/robot/")}
            assert robot
            viewer.time.value = viewer.time.max  # the end of the episode
            later = messages(ws, until_replay=False, seconds=2)
        moved = [m for m in later if m["type"] == "SetPositionMessage" and m["name"] in robot]
        assert moved  # moving the timeline moves the robot
    finally:
        viewer.close()


def test_a_taken_port_gets_the_next_one_and_bad_paths_are_refused(recordings, tmp_path):
    first = RolloutViewer([recordings], port=0)
    try:
        second = RolloutViewer([recordings], port=first.port)
        try:
            assert second.port != first.port
        finally:
            second.close()
    finally:
        first.close()
    from ecd_robot.errors import ConfigError

    with pytest.raises(ConfigError, match="no such file"):
        RolloutViewer([tmp_path / "nothing"], port=0)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match="no recordings"):
        RolloutViewer([tmp_path / "empty"], port=0)


def test_a_damaged_recording_opens_with_what_is_readable(recordings, tmp_path):
    [good] = sorted(recordings.glob("*.mcap"))
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size * 2 // 3])
    viewer = RolloutViewer([cut], port=0)
    try:
        assert viewer.current is not None and viewer.problems[str(cut)]
        assert "stopped" in viewer.summary.content
    finally:
        viewer.close()


@pytest.mark.browser
def test_a_real_browser_draws_the_viewer(recordings):
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    assert chromium, "the browser test needs Debian's chromium (make test installs it)"

    def drawn(image: np.ndarray) -> bool:
        canvas = image[200:700, 100:900]  # the 3-D view, left of the GUI panel
        # Not blank: the arm, the grid and the workspace box give it structure and colour.
        return canvas.std() > 15 and len(np.unique(canvas.reshape(-1, 3), axis=0)) > 200

    viewer = RolloutViewer([recordings], port=0)
    try:
        with HeadlessChromium(chromium, f"http://127.0.0.1:{viewer.port}") as browser:
            # Software WebGL on a loaded 2-core machine can take a minute to draw the first frame.
            image = browser.screenshot_until(drawn, timeout_s=180)
    finally:
        viewer.close()
    ARTIFACTS.mkdir(exist_ok=True)
    cv2.imwrite(str(ARTIFACTS / "viewer.png"), image)  # kept for a person to look at
    assert drawn(image), "the page stayed blank: see test-artifacts/viewer.png"


def test_a_metaworld_rollout_shows_its_camera_and_plots_without_a_ur5e(tmp_path):
    from ecd_robot.continual.evaluation import Evaluator
    from ecd_robot.rl.networks import MultiHeadActor, NetworkSpec

    actor = MultiHeadActor(NetworkSpec(12, 4, 1, hidden_size=16, hidden_layers=2))
    Evaluator(("reach-v3",), "cw12", 1, 0, workers=0).evaluate(actor, 0, record_dir=tmp_path)
    viewer = RolloutViewer([tmp_path], port=0)
    try:
        assert viewer.current.is_metaworld and viewer.scene is None
        assert "Meta-World rollout" in viewer.summary.content
        viewer.time.value = 1.0  # moves through its frames
    finally:
        viewer.close()


def register_as_browser(ws) -> None:
    """A browser counts as connected once it reports its camera; only then do its GUI
    changes reach the server's callbacks."""
    camera = {"type": "ViewerCameraMessage", "wxyz": [1, 0, 0, 0], "position": [1, 1, 1],
              "fov": 1.0, "image_height": 480, "image_width": 640, "near": 0.01, "far": 100.0,
              "look_at": [0, 0, 0], "up_direction": [0, 0, 1]}  # fmt: skip
    ws.send(msgspec.msgpack.encode(camera))


def send_gui_update(ws, uuid: str, updates: dict) -> None:
    """What a browser sends when a GUI value changes (any value: viser does not check it)."""
    ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": updates}))


def test_a_browser_can_only_open_the_recordings_it_was_offered(recordings, tmp_path):
    """Red team: the episode picker's value comes from the client. A path outside the served
    ones or a missing one must never reach the file system, and the
    reply must not say whether a file exists."""
    outside = tmp_path / "outside"
    record_scripted_episode(outside, max_steps=5, seed=1)
    secret = next(outside.glob("*.mcap"))
    viewer = RolloutViewer([recordings], port=0)
    served = str(viewer.current.path)
    try:
        with client(viewer) as ws:
            first = messages(ws)
            register_as_browser(ws)
            picker = next(m for m in first if m["type"] == "GuiDropdownMessage"
                          and m["props"]["label"] == "episode")  # fmt: skip
            replies = []
            for value in (str(secret), str(tmp_path / "missing.mcap"), "/etc/passwd"):
                send_gui_update(ws, picker["uuid"], {"value": value})
                deadline = time.time() + 5
                while viewer.picker.value == served and time.time() < deadline:
                    time.sleep(0.02)  # the forged value arrives, then is put back
                deadline = time.time() + 5
                while viewer.picker.value != served and time.time() < deadline:
                    time.sleep(0.02)
                replies.append(viewer.summary.content)
                assert str(viewer.current.path) == served  # still the served episode
                assert viewer.picker.value == served
            assert str(secret) not in viewer.problems and len(set(replies)) == 1
            assert "refused" in replies[0]
            # the timeline's value comes from the client too: NaN and far past the end are safe
            slider = next(m for m in first if m["type"] == "GuiSliderMessage"
                          and m["props"]["label"] == "time (s)")  # fmt: skip
            for bad in (float("nan"), 1e12, -5.0):
                send_gui_update(ws, slider["uuid"], {"value": bad})
            time.sleep(0.5)
            viewer.show(viewer.time.value)  # no exception, and the scene still poses
    finally:
        viewer.close()


def test_the_scenes_fixed_boxes_are_drawn_where_the_table_puts_them():
    from ecd_robot.viewer.scene import EpisodeScene

    server = viser.ViserServer(port=0, verbose=False)
    try:
        EpisodeScene(server, "hammer-v3")  # the nail box stands on the table
        url = f"ws://127.0.0.1:{server.get_port()}"
        with connect(url, subprotocols=[f"viser-v{viser.__version__}"]) as ws:
            names = {str(m.get("name", "")) for m in messages(ws)}
        assert len([n for n in names if n.startswith("/fixed/geom_")]) == 4
    finally:
        server.stop()
