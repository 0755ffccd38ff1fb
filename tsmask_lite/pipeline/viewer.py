"""The 3D rollout viewer: recorded episodes in the browser with viser (mjviser for the MuJoCo scene).

``RolloutViewer`` serves one or more episode files on 127.0.0.1 (unless told otherwise): the MuJoCo
scene, a timeline slider, play/pause and speed, an episode picker, the instruction and the success
flag, the front and wrist images of the current step, and optionally a predicted action chunk per
step drawn as a 3D path of the end effector. ``stop()`` frees the port. ``export_html`` writes a
self-contained HTML replay (viser's scene serializer) for notebooks.

Episodes replay exactly: each file stores the physics state (``qpos``) of every step, which is set
and pushed through MuJoCo's kinematics; nothing is re-simulated. The conversion of MuJoCo geoms to
viser meshes is mjviser's (``ViserMujocoScene``), a maintained library that handles the
primitives, materials and batching this would otherwise need.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np
import viser
from mjviser import ViserMujocoScene

from tsmask_lite.envs import make
from tsmask_lite.pipeline.data import load_episode
from tsmask_lite.utils.atomic import atomic_path

CAMERA_POSITION = (0.0, -0.75, 0.6)
CAMERA_LOOK_AT = (0.0, 0.0, 0.0)


class _Scene:
    """One task's MuJoCo model in a viser server, set from stored qpos."""

    def __init__(self, server: viser.ViserServer, task: str) -> None:
        env = make(task, seed=0)
        env.reset()
        self.physics = env.physics
        self.model, self.data = env.physics.model.ptr, env.physics.data.ptr
        self.scene = ViserMujocoScene(server, self.model, num_envs=1)
        self.scene.camera_tracking_enabled = False
        self.tcp_site = env.task.robot.tcp.full_identifier

    def set_qpos(self, qpos: np.ndarray) -> None:
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        self.scene.update_from_mjdata(self.data)


def _server(host: str, port: int) -> viser.ViserServer:
    server = viser.ViserServer(host=host, port=port, verbose=False)
    server.scene.set_up_direction("+z")
    server.initial_camera.position = CAMERA_POSITION
    server.initial_camera.look_at = CAMERA_LOOK_AT
    return server


class RolloutViewer:
    """Live viewer of recorded episodes; ``predicted[i][t]`` (K, 3) draws a predicted path at step t
    (by default the ``predicted_path`` a policy rollout file stores, if any)."""

    def __init__(self, episodes: Sequence[str | Path], host: str = "127.0.0.1", port: int = 8080,
                 predicted: Sequence[Sequence[np.ndarray] | None] | None = None) -> None:
        if not episodes:
            raise ValueError("give at least one episode file")
        self.paths = [Path(p) for p in episodes]
        self.episodes = [load_episode(p) for p in self.paths]
        if predicted is None:
            predicted = [ep.get("predicted_path") for ep in self.episodes]
        self.predicted = list(predicted)
        self.server = _server(host, port)
        self._scenes: dict[str, _Scene] = {}
        self._lock = threading.RLock()
        self._playing = False
        self._stopped = threading.Event()
        gui = self.server.gui
        names = [f"{i}: {p.stem}" for i, p in enumerate(self.paths)]
        self.picker = gui.add_dropdown("episode", names, initial_value=names[0])
        self.info = gui.add_markdown("")
        self.slider = gui.add_slider("step", min=0, max=1, step=1, initial_value=0)
        self.play_button = gui.add_button("play / pause")
        self.speed = gui.add_slider("speed (x real time)", min=0.25, max=4.0, step=0.25, initial_value=1.0)
        first = self.episodes[0]
        self.front = gui.add_image(first["front"][0], label="front")
        self.wrist = gui.add_image(first["wrist"][0], label="wrist")
        self.picker.on_update(lambda _: self.select(names.index(self.picker.value)))
        self.slider.on_update(lambda _: self.show(int(self.slider.value)))
        self.play_button.on_click(lambda _: self.toggle())
        self.current = 0
        self.select(0)
        self._thread = threading.Thread(target=self._play_loop, daemon=True)
        self._thread.start()

    @classmethod
    def from_policy(cls, checkpoint: str | Path, task: str, seeds: Sequence[int], out: str | Path,
                    host: str = "127.0.0.1", port: int = 8080) -> RolloutViewer:
        """Run the policy in ``checkpoint`` on ``task`` at each layout seed, save the rollouts under
        ``out`` and open them, each step showing the action chunk the policy had predicted."""
        from tsmask_lite.pipeline.evaluate import run_episodes, save_rollout
        from tsmask_lite.pipeline.policy import TSMaskPolicy

        policy, _ = TSMaskPolicy.load(checkpoint)
        results = run_episodes(policy, task, list(seeds), record=True)
        files = [save_rollout(Path(out) / f"{task.replace('/', '__')}__seed{r['seed']}.npz", r) for r in results]
        return cls(files, host=host, port=port)

    @property
    def url(self) -> str:
        """Where to open the viewer."""
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    def _scene(self, task: str) -> _Scene:
        if task not in self._scenes:
            if self._scenes:                       # another task's model: clear the 3D scene first
                self.server.scene.reset()
            self._scenes = {task: _Scene(self.server, task)}
        return self._scenes[task]

    def select(self, index: int) -> None:
        """Show episode ``index`` from its first step."""
        with self._lock:
            self.current = index
            ep = self.episodes[index]
            self._scene(str(ep["task"]))
            self.info.content = (f"**{ep['instruction']}**  \n{ep['task']} · seed {int(ep['seed'])} · "
                                 f"{'success' if bool(ep['success']) else 'failure'} · {len(ep['actions'])} steps")
            self.slider.max = len(ep["actions"]) - 1
            self.slider.value = 0
        self.show(0)

    def show(self, t: int) -> None:
        """Show step ``t`` of the current episode: scene, images and predicted path."""
        with self._lock:
            ep = self.episodes[self.current]
            t = int(np.clip(t, 0, len(ep["actions"]) - 1))
            if int(self.slider.value) != t:
                self.slider.value = t          # keeps the timeline in step when called from code
            self._scene(str(ep["task"])).set_qpos(ep["qpos"][t])
            self.front.image = ep["front"][t]
            self.wrist.image = ep["wrist"][t]
            paths = self.predicted[self.current]
            if paths is not None and paths[t] is not None:
                self.server.scene.add_spline_catmull_rom("/predicted_chunk", points=np.asarray(paths[t]),
                                                         color=(230, 159, 0), thickness=0.004)

    def toggle(self) -> None:
        """Play or pause."""
        self._playing = not self._playing

    def _play_loop(self) -> None:
        while not self._stopped.is_set():
            if self._playing:
                nxt = int(self.slider.value) + 1
                if nxt > self.slider.max:
                    self._playing = False
                else:
                    self.slider.value = nxt
            time.sleep(0.05 / float(self.speed.value))

    def stop(self) -> None:
        """Stop playing and shut the server down (frees the port)."""
        self._stopped.set()
        self._thread.join(timeout=2)
        self.server.stop()


PATH_COLOURS = ((0, 114, 178), (86, 180, 233), (0, 158, 115), (240, 228, 66), (230, 159, 0), (213, 94, 0),
                (204, 121, 167), (0, 0, 0))


def export_html(episode: str | Path, out: str | Path, stride: int = 2, fps: float = 20.0,
                paths: Sequence[np.ndarray] = (), stop: int | None = None) -> Path:
    """Write a self-contained HTML replay of one episode (every ``stride``-th step, up to ``stop``) to
    ``out``; ``paths`` (each (K, 3)) are drawn one after another as end-effector paths, for example a
    chunk's path after each ReMask iteration."""
    ep = load_episode(episode)
    server = _server("127.0.0.1", 8099)
    try:
        scene = _Scene(server, str(ep["task"]))
        scene.set_qpos(ep["qpos"][0])
        serializer = server.get_scene_serializer()
        for k, points in enumerate(paths):
            server.scene.add_spline_catmull_rom(f"/paths/{k}", points=np.asarray(points),
                                                color=PATH_COLOURS[k % len(PATH_COLOURS)], thickness=0.004)
            serializer.insert_sleep(0.5)
        for t in range(0, len(ep["qpos"]) if stop is None else min(stop, len(ep["qpos"])), stride):
            scene.set_qpos(ep["qpos"][t])
            serializer.insert_sleep(stride / fps)
        html = serializer.as_html()
    finally:
        server.stop()
    out = Path(out)
    with atomic_path(out) as tmp:
        tmp.write_text(html)
    return out
