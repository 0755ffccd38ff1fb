"""The 3D rollout viewer: static HTML export, the live server on 127.0.0.1, each episode's layout (bin and
plate), and a real browser render compared with MuJoCo's render of the same state from the same camera, its
GUI panel filled."""

import base64
import contextlib
import itertools
import json
import os
import re
import shutil
import socket
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import msgspec  # noqa: E402  (msgspec, zstandard, websockets: viser's own dependencies; its recordings are
import mujoco  # noqa: E402    zstd-compressed msgpack, its server runs on websockets)
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import zstandard  # noqa: E402
from websockets.sync.client import connect  # noqa: E402

from tsmask_lite.envs import make  # noqa: E402
from tsmask_lite.pipeline.collect import collect, episode_path  # noqa: E402
from tsmask_lite.pipeline.viewer import CAMERA_LOOK_AT, CAMERA_POSITION, RolloutViewer, export_html  # noqa: E402

TASK = "object/red_cube_in_bin"
OTHER_SEED = 5                # a layout whose bin and plate lie elsewhere than seed 0's
CHROMIUM = shutil.which("chromium")


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    out = tmp_path_factory.mktemp("viewer_demo")
    collect(out, [TASK], episodes=1, seed=0)
    return episode_path(out, TASK, 0)


@pytest.fixture(scope="module")
def other_episode(tmp_path_factory):
    out = tmp_path_factory.mktemp("viewer_demo_other")
    collect(out, [TASK], episodes=1, seed=OTHER_SEED)        # the first episode of a task gets the collection seed
    path = episode_path(out, TASK, 0)
    assert int(np.load(path)["seed"]) == OTHER_SEED
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _embedded_scene(html: str) -> bytes:
    match = re.search(r'__VISER_EMBED_DATA__="([^"]+)"', html)
    assert match, "no embedded scene in the HTML"
    raw = base64.b64decode(match.group(1))
    return zstandard.ZstdDecompressor().decompressobj().decompress(raw[raw.find(b"\x28\xb5\x2f\xfd"):])


def _recorded_messages(scene: bytes) -> list[dict]:
    """The messages of a decompressed recording (an 8-byte length, then msgpack), in order."""
    length = int.from_bytes(scene[:8], "little")
    return [message for _, message in msgspec.msgpack.decode(scene[8:8 + length])["messages"]]


def _layout_positions(seed: int) -> dict[str, np.ndarray]:
    """Where the bin and the plate stand at layout ``seed``, from the task's own environment."""
    env = make(TASK, seed=seed)
    env.random_state.seed(seed)
    env.reset()
    return {body: env.physics.named.data.xpos[f"{body}/"].copy() for body in ("bin", "plate")}


def test_static_html_export_contains_the_scene(episode, tmp_path):
    out = export_html(episode, tmp_path / "replay.html", stride=4)
    html = out.read_text()
    assert html.startswith("<!doctype html>")
    assert not re.search(r'<(script|link)[^>]+(src|href)="https?://', html), "self-contained: nothing fetched from outside"
    scene = _embedded_scene(html)
    for node in (b"/mujoco/world/table", b"/mujoco/bin", b"/mujoco/plate", b"/mujoco/cube0_red", b"/mujoco/gantry.hand"):
        assert node in scene, f"{node.decode()} is in the recording"
    assert b"tcp" not in scene, "the invisible (alpha 0) tcp site is not drawn"
    assert b"/lights/key" in scene and b"/lights/fill" in scene, "the arena's lights are in the recording"
    frames = len(range(0, len(np.load(episode)["qpos"]), 4))
    assert scene.count(b"SetPositionMessage") >= frames, "a pose update of the moving bodies per frame"


def test_replay_places_the_bin_and_plate_where_each_episodes_layout_has_them(episode, other_episode, tmp_path):
    layouts = {seed: _layout_positions(seed) for seed in (0, OTHER_SEED)}
    assert np.abs(layouts[0]["bin"] - layouts[OTHER_SEED]["bin"]).max() > 0.05, "the two layouts differ"
    viewer = RolloutViewer([episode, other_episode], port=_free_port())
    try:
        scene = viewer._scene(TASK)
        for index, seed in ((0, 0), (1, OTHER_SEED), (0, 0)):      # as loaded, then picked in the dropdown
            if index != viewer.current:
                viewer.picker.value = viewer.picker.options[index]
            assert viewer.current == index
            for body, position in layouts[seed].items():
                frame = scene.frames[scene.model.body(f"{body}/").id]
                np.testing.assert_allclose(frame.position, position, atol=1e-9,
                                           err_msg=f"episode {index} (seed {seed}): the {body}'s frame")
    finally:
        viewer.stop()

    messages = _recorded_messages(_embedded_scene(export_html(other_episode, tmp_path / "replay.html", stride=30).read_text()))
    for body, position in layouts[OTHER_SEED].items():
        recorded = [m["position"] for m in messages if m["type"] == "SetPositionMessage" and m["name"] == f"/mujoco/{body}"]
        assert recorded, f"the {body}'s pose is in the recording"
        np.testing.assert_allclose(recorded, [position] * len(recorded), atol=1e-9,
                                   err_msg=f"the exported {body} (seed {OTHER_SEED})")


def test_live_viewer_serves_on_localhost_and_stops(episode):
    port = _free_port()
    viewer = RolloutViewer([episode], port=port)
    try:
        assert viewer.url == f"http://127.0.0.1:{port}"
        assert urllib.request.urlopen(viewer.url, timeout=10).status == 200
        viewer.show(5)
        assert int(viewer.slider.value) == 5 and viewer.slider.max == len(viewer.episodes[0]["actions"]) - 1
        assert "put the red cube in the bin" in viewer.info.content and "success" in viewer.info.content
    finally:
        viewer.stop()
    with pytest.raises(OSError):
        urllib.request.urlopen(f"http://127.0.0.1:{port}", timeout=2)


def test_viewer_rejects_a_corrupt_episode(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not an npz")
    with pytest.raises(ValueError, match="bad.npz is corrupt"):
        RolloutViewer([bad], port=_free_port())


def test_viewer_takes_a_folder_of_episodes_and_names_an_empty_one(tmp_path, episode):
    with pytest.raises(ValueError, match="holds no episode files"):
        RolloutViewer(str(tmp_path), port=_free_port())
    with pytest.raises(ValueError, match="is a folder, not an episode file"):
        RolloutViewer([tmp_path], port=_free_port())
    with pytest.raises(FileNotFoundError, match="gone.npz does not exist"):
        RolloutViewer(tmp_path / "gone.npz", port=_free_port())
    viewer = RolloutViewer(str(episode.parent), port=_free_port())
    try:
        assert viewer.paths == [episode]
    finally:
        viewer.stop()


SHOT_STEP, SHOT_SIZE = 30, (1280, 800)
CLEARLY_RED = 150, 2.0       # R above 150 and above twice G and twice B
COLOUR_TOLERANCE = 40        # per channel, of 255
PANEL_LEFT = 940             # viser's GUI panel: the screenshot's columns from here on
GUI_TEXT = ("episode", "put the red cube in the bin", "step", "play / pause", "speed (x real time)", "front", "wrist")
BUTTON_BLUE, BUTTON_PIXELS = np.array([34, 139, 230]), 3000    # the filled play / pause button (Mantine's blue)


def _mujoco_reference(episode, fov: float):
    """MuJoCo's render of step SHOT_STEP from the viewer's initial camera at the screenshot's size: RGB and,
    per pixel, the geom drawn there (-1 for none), with the geoms' ids by name."""
    env = make(TASK, seed=0)
    env.reset()
    model, data = env.physics.model.ptr, env.physics.data.ptr
    data.qpos[:] = np.load(episode)["qpos"][SHOT_STEP]
    mujoco.mj_kinematics(model, data)
    width, height = SHOT_SIZE
    model.vis.global_.offwidth, model.vis.global_.offheight, model.vis.global_.fovy = width, height, np.degrees(fov)
    offset = np.subtract(CAMERA_POSITION, CAMERA_LOOK_AT)
    camera = mujoco.MjvCamera()
    camera.lookat[:], camera.distance = CAMERA_LOOK_AT, np.linalg.norm(offset)
    camera.azimuth = np.degrees(np.arctan2(-offset[1], -offset[0]))
    camera.elevation = -np.degrees(np.arcsin(offset[2] / camera.distance))
    renderer = mujoco.Renderer(model, height, width)
    try:
        renderer.update_scene(data, camera=camera)
        rgb = renderer.render().astype(int)
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera=camera)
        ids = renderer.render()[..., 0]
    finally:
        renderer.close()
    return rgb, ids, {model.geom(i).name: i for i in range(model.ngeom)}


def _compare(image, reference, ids, names) -> dict[str, float]:
    """The screenshot (RGB) against MuJoCo's render, pixel by pixel (the two cameras are the same)."""
    image = image.astype(int)
    keep = np.ones(ids.shape, bool)         # not viser's overlays: the GUI panel, the software-WebGL notice, the axes
    keep[:, PANEL_LEFT:] = keep[:195, :315] = keep[730:, :70] = False

    def inside(geom: str, margin: int = 5) -> np.ndarray:   # the geom's pixels, its edges left out
        return cv2.erode((ids == names[geom]).astype(np.uint8), np.ones((margin, margin), np.uint8)).astype(bool) & keep

    def mean_distance(mask: np.ndarray) -> float:
        return float(np.linalg.norm(image[mask].mean(0) - reference[mask].mean(0)))

    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    clearly_red = (r > CLEARLY_RED[0]) & (r > CLEARLY_RED[1] * g) & (r > CLEARLY_RED[1] * b) & keep
    red_cube, table = inside("cube0_red/cube"), inside("table", 9)
    below_table = inside("floor", 9)
    below_table[: np.nonzero((ids == names["table"]).any(1))[0].max() + 5] = False   # image rows under the table
    off = np.abs(image - reference).max(-1) > COLOUR_TOLERANCE
    return {"arrived": bool(np.abs(image[red_cube].mean(0) - image[table].mean(0)).max() > 30),   # the cube stands out
            "red_pixels": int(clearly_red.sum()), "red_cube_share": float(clearly_red[red_cube].mean()),
            "table_distance": mean_distance(table),
            "cube_distance": max(mean_distance(inside(f"cube{i}_{c}/cube")) for i, c in enumerate(("red", "green", "blue"))),
            "below_table_off": float(off[below_table].mean()), "scene_off": float(off[(ids >= 0) & keep].mean())}


def _gui_panel(image: np.ndarray, text: str) -> dict:
    """What of the viewer's GUI the page holds (its text) and shows (the play / pause button's pixels)."""
    return {"missing": [t for t in GUI_TEXT if t not in text],
            "button_pixels": int((np.abs(image[:, PANEL_LEFT:].astype(int) - BUTTON_BLUE).max(-1) < 15).sum())}


@contextlib.contextmanager
def _devtools_page(url: str, size: tuple[int, int]):
    """Headless chromium showing ``url`` in a ``size`` viewport; yields ``call(method, **params)``, which returns
    a DevTools protocol command's result."""
    profile = tempfile.mkdtemp()
    proc = subprocess.Popen([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                             "--disable-background-networking", "--disable-component-update", "--disable-sync",
                             "--enable-unsafe-swiftshader", "--window-size={},{}".format(*size),
                             "--remote-debugging-port=0", f"--user-data-dir={profile}", "about:blank"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        port_file, deadline = Path(profile) / "DevToolsActivePort", time.monotonic() + 60
        while not (port_file.exists() and len(port_file.read_text().split()) >= 2):   # its port, then its path
            assert proc.poll() is None and time.monotonic() < deadline, "chromium's DevTools server did not start"
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        pages = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=30))
        page = next(p["webSocketDebuggerUrl"] for p in pages if p["type"] == "page")
        with connect(page, max_size=None, open_timeout=30) as ws:
            ids = itertools.count(1)

            def call(method: str, **params) -> dict:
                ws.send(json.dumps({"id": (i := next(ids)), "method": method, "params": params}))
                while (reply := json.loads(ws.recv(timeout=120))).get("id") != i:
                    pass                       # an event, not the reply
                assert "error" not in reply, f"{method}: {reply['error']}"
                return reply["result"]

            call("Emulation.setDeviceMetricsOverride", width=size[0], height=size[1], deviceScaleFactor=1, mobile=False)
            call("Page.navigate", url=url)
            yield call
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        shutil.rmtree(profile, ignore_errors=True)


@pytest.mark.skipif(CHROMIUM is None and not os.environ.get("CI"), reason="Debian chromium not installed (.ci/run installs it)")
def test_browser_renders_the_3d_scene_as_mujoco_does_and_the_gui_panel(episode, tmp_path):
    assert CHROMIUM, "CI must install Debian chromium for the browser test"
    viewer = RolloutViewer([episode], port=_free_port())
    try:
        viewer.show(SHOT_STEP)
        reference, ids, names = _mujoco_reference(episode, viewer.server.initial_camera.fov)
        # the page is watched in real time until the scene and the GUI have both arrived: a shot after a fixed
        # --virtual-time-budget can land after the scene's first frame and before the GUI panel has filled
        with _devtools_page(viewer.url, SHOT_SIZE) as call:
            deadline = time.monotonic() + 240
            while True:
                time.sleep(1.0)
                text = call("Runtime.evaluate", expression="document.body ? document.body.innerText : ''",
                            returnByValue=True)["result"].get("value", "")
                png = base64.b64decode(call("Page.captureScreenshot", format="png")["data"])
                image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
                assert image.shape[:2] == SHOT_SIZE[::-1], f"the viewport is {image.shape[1]}x{image.shape[0]}"
                seen, gui = _compare(image, reference, ids, names), _gui_panel(image, text)
                if seen["arrived"] and not gui["missing"] and gui["button_pixels"] > BUTTON_PIXELS:
                    break
                if time.monotonic() > deadline:
                    break
    finally:
        viewer.stop()
    cv2.imwrite(str(tmp_path / "shot.png"), image[:, :, ::-1])
    assert not gui["missing"], f"the GUI panel lacks {gui['missing']} (page text: {text!r})"
    assert gui["button_pixels"] > BUTTON_PIXELS, f"the GUI panel does not show the play / pause button ({gui})"
    assert seen["arrived"], f"the table and the cubes are missing from the screenshot ({seen})"
    assert seen["red_pixels"] >= 200 and seen["red_cube_share"] > 0.5, (
        f"the red cube is not clearly red: {seen['red_pixels']} clearly red pixels, "
        f"{seen['red_cube_share']:.0%} of the cube's ({seen})")
    assert seen["table_distance"] < 30, f"the table's mean colour is {seen['table_distance']:.0f} from MuJoCo's ({seen})"
    assert seen["cube_distance"] < 60, f"a cube's mean colour is {seen['cube_distance']:.0f} from MuJoCo's ({seen})"
    assert seen["below_table_off"] < 0.01, (
        f"{seen['below_table_off']:.1%} of the floor below the table differs from MuJoCo's floor by more than "
        f"{COLOUR_TOLERANCE} (something is drawn there that MuJoCo does not draw) ({seen})")
    assert seen["scene_off"] < 0.02, (
        f"{seen['scene_off']:.1%} of the pixels MuJoCo draws differ from it by more than {COLOUR_TOLERANCE} ({seen})")
