"""The 3D rollout viewer: static HTML export, the live server on 127.0.0.1, and a real browser render."""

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
import pytest  # noqa: E402
import zstandard  # noqa: E402  (viser's own dependency: its recordings are zstd-compressed)

from tsmask_lite.pipeline.collect import collect, episode_path  # noqa: E402
from tsmask_lite.pipeline.viewer import RolloutViewer, export_html  # noqa: E402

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
    assert b"fixed_bodies" in scene, "the table, bin and plate are in the recording"
    import numpy as np
    frames = len(range(0, len(np.load(episode)["qpos"]), 4))
    assert scene.count(b"batched_positions") >= frames, "one pose update of the moving bodies per frame"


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


def _cube_and_table_pixels(shot) -> tuple[int, int, int, int]:
    image = cv2.imread(str(shot))[:, :, ::-1].astype(int)
    scene = image[250:620, 330:930]             # the table from the initial camera; the GUI panel lies to the right
    r, g, b = scene[..., 0], scene[..., 1], scene[..., 2]
    saturation = scene.max(-1) - scene.min(-1)
    red_cube = ((r > g + 40) & (r > b + 40)).sum()
    green_and_blue_cubes = (((g > r + 30) | (b > r + 30)) & (saturation > 30)).sum()
    table = ((abs(r - g) < 20) & (r > g) & (g > b) & (r > 150) & (saturation < 40)).sum()   # a pale warm grey
    return red_cube, green_and_blue_cubes, table, r.size


@pytest.mark.skipif(CHROMIUM is None and not os.environ.get("CI"), reason="Debian chromium not installed (.ci/run installs it)")
def test_browser_renders_the_3d_scene(episode, tmp_path):
    assert CHROMIUM, "CI must install Debian chromium for the browser test"
    viewer = RolloutViewer([episode], port=_free_port())
    shot = tmp_path / "shot.png"
    try:
        viewer.show(30)
        command = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                   "--disable-background-networking", "--disable-component-update", "--disable-sync",
                   "--enable-unsafe-swiftshader", "--window-size=1280,800",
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
            red_cube, green_and_blue_cubes, table, pixels = _cube_and_table_pixels(shot)
            if red_cube > 200 and green_and_blue_cubes > 400:
                break
    finally:
        viewer.stop()
    assert red_cube > 200 and green_and_blue_cubes > 400, (
        f"the cubes are missing from the screenshot ({red_cube} red, {green_and_blue_cubes} green/blue pixels)")
    assert table > 0.2 * pixels, f"the table is missing ({table} of {pixels} pixels)"
