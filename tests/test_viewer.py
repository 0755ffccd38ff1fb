"""The 3D rollout viewer: static HTML export, the live server on 127.0.0.1, and a real browser render
compared with MuJoCo's render of the same state from the same camera."""

import base64
import os
import re
import shutil
import socket
import subprocess
import tempfile
import urllib.request

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import zstandard  # noqa: E402  (viser's own dependency: its recordings are zstd-compressed)

from tsmask_lite.envs import make  # noqa: E402
from tsmask_lite.pipeline.collect import collect, episode_path  # noqa: E402
from tsmask_lite.pipeline.viewer import CAMERA_LOOK_AT, CAMERA_POSITION, RolloutViewer, export_html  # noqa: E402

TASK = "object/red_cube_in_bin"
CHROMIUM = shutil.which("chromium")


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    out = tmp_path_factory.mktemp("viewer_demo")
    collect(out, [TASK], episodes=1, seed=0)
    return episode_path(out, TASK, 0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _embedded_scene(html: str) -> bytes:
    match = re.search(r'__VISER_EMBED_DATA__="([^"]+)"', html)
    assert match, "no embedded scene in the HTML"
    raw = base64.b64decode(match.group(1))
    return zstandard.ZstdDecompressor().decompressobj().decompress(raw[raw.find(b"\x28\xb5\x2f\xfd"):])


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


SHOT_STEP, SHOT_SIZE = 30, (1280, 800)
CLEARLY_RED = 150, 2.0       # R above 150 and above twice G and twice B
COLOUR_TOLERANCE = 40        # per channel, of 255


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


def _compare(shot, reference, ids, names) -> dict[str, float]:
    """The screenshot against MuJoCo's render, pixel by pixel (the two cameras are the same)."""
    image = cv2.imread(str(shot))[:, :, ::-1].astype(int)
    keep = np.ones(ids.shape, bool)         # not viser's overlays: the GUI panel, the software-WebGL notice, the axes
    keep[:, 940:] = keep[:195, :315] = keep[730:, :70] = False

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


@pytest.mark.skipif(CHROMIUM is None and not os.environ.get("CI"), reason="Debian chromium not installed (.ci/run installs it)")
def test_browser_renders_the_3d_scene_as_mujoco_does(episode, tmp_path):
    assert CHROMIUM, "CI must install Debian chromium for the browser test"
    viewer = RolloutViewer([episode], port=_free_port())
    shot = tmp_path / "shot.png"
    try:
        viewer.show(SHOT_STEP)
        reference, ids, names = _mujoco_reference(episode, viewer.server.initial_camera.fov)
        command = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                   "--disable-background-networking", "--disable-component-update", "--disable-sync",
                   "--enable-unsafe-swiftshader", "--window-size={},{}".format(*SHOT_SIZE),
                   f"--screenshot={shot}", viewer.url]
        # software WebGL on a loaded machine can stall or shoot before the scene has arrived, so the test takes
        # up to three shots, each given twice the virtual time of the one before
        shots = 3
        for attempt in range(shots):
            budget = f"--virtual-time-budget={10000 * 2 ** attempt}"
            try:
                subprocess.run([*command, budget, f"--user-data-dir={tempfile.mkdtemp()}"], capture_output=True,
                               timeout=240, check=True)
            except subprocess.TimeoutExpired:
                if attempt == shots - 1:
                    raise
                continue
            seen = _compare(shot, reference, ids, names)
            if seen["arrived"]:
                break
    finally:
        viewer.stop()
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
