"""The 3D rollout viewer: recorded episodes in the browser with viser, drawn as MuJoCo draws them.

``RolloutViewer`` serves one or more episode files on 127.0.0.1 (unless told otherwise): the MuJoCo
scene, a timeline slider, play/pause and speed, an episode picker, the instruction and the success
flag, the camera images of the current step (front and wrist on LIBERO-mini), and optionally a predicted action chunk per
step drawn as a 3D path of the end effector. ``stop()`` frees the port. ``export_html`` writes a
self-contained HTML replay (viser's scene serializer) for notebooks.

Episodes replay exactly: each file stores the physics state (``qpos``) of every step, which is set
and pushed through MuJoCo's kinematics; nothing is re-simulated. The bin and the plate are not in
``qpos`` (nor dm_control's pedestal and target site): the task places them per layout seed through
the model's body and site poses, so the viewer takes those from the task's environment reset at the
file's ``seed`` (``layout_poses``).

The scene follows MuJoCo's renderer, so it looks like the camera images (mjviser's own scene
does not: its meshes get glTF's default metallic material with colours read as linear, under
viser's environment map and shadow-casting default lights):

- what is drawn: the geoms and sites whose group MuJoCo's default ``mjvOption`` shows (0-2) and
  whose alpha is above 0, each a viser primitive under its body's frame (boxes, cylinders,
  spheres; a plane as a thin box; other shapes as meshes from mjviser's converters);
- colour: the element's own ``rgba``, or its material's where the own is MuJoCo's default grey
  (MuJoCo's rule), given to viser as sRGB on its matte standard material;
- light: the model's, not viser's: no environment map, no default lights, no shadows (the arena
  renders without them); one ambient light (headlight plus lights), the headlight as a
  directional light from the initial camera (it does not follow the camera) and each model light
  at its pose, a spot light's cone cut at MuJoCo's cutoff with MuJoCo's half-intensity angle
  (where cos**exponent = 1/2). The browser lights in linear space and tone-maps, MuJoCo does
  neither, so intensities are MuJoCo's times pi (three.js's light units) times ``AMBIENT_GAIN``
  or ``DIFFUSE_GAIN``, fitted so the table's and the cubes' faces come out near MuJoCo's colours.
"""

from __future__ import annotations

import functools
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np
import viser
from mjviser.conversions import create_primitive_mesh, create_site_mesh, mujoco_mesh_to_trimesh

from tsmask_lite.envs import make
from tsmask_lite.pipeline.data import episode_cameras, load_episode
from tsmask_lite.utils.atomic import atomic_path

CAMERA_POSITION = (0.0, -0.75, 0.6)
CAMERA_LOOK_AT = (0.0, 0.0, 0.0)
AMBIENT_GAIN = 0.25
DIFFUSE_GAIN = 1.3
VISIBLE_GROUPS = mujoco.MjvOption().geomgroup.astype(bool)     # MuJoCo's default: groups 0, 1 and 2
_DEFAULT_RGBA = (0.5, 0.5, 0.5, 1.0)                            # MuJoCo's default geom and site rgba
_PLANE_THICKNESS = 0.002
_G = mujoco.mjtGeom


def _rgba(own: np.ndarray, matid: int, mat_rgba: np.ndarray) -> np.ndarray:
    """MuJoCo's colour rule: the element's own rgba, its material's if the own is the default grey."""
    return mat_rgba[matid] if matid >= 0 and np.allclose(own, _DEFAULT_RGBA) else own


def _node(name: str, fallback: str) -> str:
    """A MuJoCo name as one viser path component (composer names contain '/')."""
    return name.strip("/").replace("/", ".") or fallback


def _rotate(quat: np.ndarray, vec: Sequence[float]) -> np.ndarray:
    """``vec`` rotated by the unit quaternion ``quat`` (w, x, y, z)."""
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, np.asarray(vec, dtype=float), np.asarray(quat, dtype=float))
    return out


def _add_shape(server: viser.ViserServer, path: str, model: mujoco.MjModel, kind: str, i: int) -> None:
    """Draw geom or site ``i`` at ``path``, in its body's frame."""
    el = model.geom(i) if kind == "geom" else model.site(i)
    rgba = _rgba(el.rgba, int(el.matid[0]), model.mat_rgba)
    kw = dict(color=tuple(int(round(255 * c)) for c in np.clip(rgba[:3], 0, 1)),
              opacity=None if rgba[3] >= 1 else float(rgba[3]), cast_shadow=False, receive_shadow=False,
              position=el.pos, wxyz=el.quat)
    gtype, size = int(el.type[0]), el.size
    if gtype == int(_G.mjGEOM_BOX):
        server.scene.add_box(path, dimensions=2 * size, **kw)
    elif gtype == int(_G.mjGEOM_PLANE):        # MuJoCo draws a plane of size 0 out to the far clip plane
        half = [s if s > 0 else 10.0 for s in size[:2]]
        kw["position"] = el.pos + _rotate(el.quat, (0, 0, -_PLANE_THICKNESS / 2))
        server.scene.add_box(path, dimensions=(2 * half[0], 2 * half[1], _PLANE_THICKNESS), **kw)
    elif gtype == int(_G.mjGEOM_CYLINDER):
        server.scene.add_cylinder(path, radius=size[0], height=2 * size[1], radial_segments=48, **kw)
    elif gtype == int(_G.mjGEOM_SPHERE):
        server.scene.add_icosphere(path, radius=size[0], subdivisions=3, **kw)
    else:                                 # capsule, ellipsoid, mesh, height field: mjviser's meshes
        mesh = (create_site_mesh(model, i) if kind == "site" else
                mujoco_mesh_to_trimesh(model, i) if gtype == int(_G.mjGEOM_MESH) else create_primitive_mesh(model, i))
        server.scene.add_mesh_simple(path, vertices=mesh.vertices, faces=mesh.faces, **kw)


def _add_lights(server: viser.ViserServer, model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """MuJoCo's lights in place of viser's (see the module docstring)."""
    server.scene.configure_environment_map(hdri=None)
    server.scene.configure_default_lights(enabled=False, cast_shadow=False)

    def colour(rgb: np.ndarray) -> tuple[tuple[int, int, int], float]:
        peak = float(np.max(rgb))
        return tuple(int(round(255 * c / peak)) for c in rgb) if peak > 0 else (0, 0, 0), peak

    head = model.vis.headlight
    ambient, strength = colour(np.asarray(head.ambient) + model.light_ambient[model.light_active].sum(0))
    server.scene.add_light_ambient("/lights/ambient", color=ambient, intensity=np.pi * AMBIENT_GAIN * strength)
    if head.active:
        rgb, strength = colour(np.asarray(head.diffuse))
        server.scene.add_light_directional("/lights/headlight", color=rgb, intensity=np.pi * DIFFUSE_GAIN * strength,
                                           position=np.subtract(CAMERA_POSITION, CAMERA_LOOK_AT))
    for i in np.flatnonzero(model.light_active):
        rgb, strength = colour(model.light_diffuse[i])
        intensity = np.pi * DIFFUSE_GAIN * strength
        pos, direction, path = data.light_xpos[i], data.light_xdir[i], f"/lights/{_node(model.light(i).name, f'light{i}')}"
        ltype = int(model.light_type[i])
        if ltype == int(mujoco.mjtLightType.mjLIGHT_DIRECTIONAL):     # shines from its position towards the origin
            server.scene.add_light_directional(path, color=rgb, intensity=intensity, position=-direction)
        elif ltype == int(mujoco.mjtLightType.mjLIGHT_POINT):
            server.scene.add_light_point(path, color=rgb, intensity=intensity, decay=0.0, position=pos)
        elif ltype == int(mujoco.mjtLightType.mjLIGHT_SPOT):
            cutoff, exponent = np.radians(model.light_cutoff[i]), model.light_exponent[i]
            half = np.arccos(2 * 0.5 ** (1 / exponent) - 1) if exponent > 0 else cutoff
            server.scene.add_light_spot(path, color=rgb, intensity=intensity, angle=float(min(half, cutoff)),
                                        penumbra=1.0, decay=0.0, direction=direction, position=pos)


LAYOUT_FIELDS = ("body_pos", "body_quat", "site_pos")


@functools.lru_cache(maxsize=64)
def layout_poses(task: str, seed: int) -> tuple[np.ndarray, ...]:
    """The model's ``LAYOUT_FIELDS`` (read-only) at layout ``seed`` of ``task``, as the episode
    recorded at that seed had them (the environment seeded and reset, as collection and evaluation do)."""
    env = make(task, seed=seed)
    env.random_state.seed(seed)
    env.reset()
    model = env.physics.model.ptr
    poses = tuple(getattr(model, field).copy() for field in LAYOUT_FIELDS)
    for array in poses:
        array.flags.writeable = False
    return poses


class _Scene:
    """One task's MuJoCo model in a viser server, set from a layout seed and stored qpos."""

    def __init__(self, server: viser.ViserServer, task: str, seed: int = 0) -> None:
        env = make(task)                           # the model; its body poses are the layout's, below
        env.reset()
        self.task, self.seed = task, int(seed)
        self.physics = env.physics
        self.model, self.data = env.physics.model.ptr, env.physics.data.ptr
        self._set_layout_fields()
        self.server = server
        model, data = self.model, self.data
        mujoco.mj_kinematics(model, data)
        _add_lights(server, model, data)
        self.frames: dict[int, viser.FrameHandle] = {}
        drawn = {"geom": (model.ngeom, model.geom_bodyid, model.geom_group, model.geom_rgba, model.geom_matid),
                 "site": (model.nsite, model.site_bodyid, model.site_group, model.site_rgba, model.site_matid)}
        for kind, (count, bodies, groups, rgbas, matids) in drawn.items():
            for i in range(count):
                group, alpha = int(groups[i]), _rgba(rgbas[i], int(matids[i]), model.mat_rgba)[3]
                if group >= len(VISIBLE_GROUPS) or not VISIBLE_GROUPS[group] or alpha <= 0:
                    continue
                body = int(bodies[i])
                if body not in self.frames:
                    self.frames[body] = server.scene.add_frame(
                        f"/mujoco/{_node(model.body(body).name, f'body{body}')}", show_axes=False,
                        position=data.xpos[body], wxyz=data.xquat[body])
                name = getattr(model, kind)(i).name
                _add_shape(server, f"{self.frames[body].name}/{_node(name, f'{kind}{i}')}", model, kind, i)
        # bodies welded to the world (table, bin, plate) move only with the layout (set_layout)
        self.moving = [b for b in self.frames if model.body_weldid[b] != 0 or model.body_mocapid[model.body_rootid[b]] >= 0]

    def set_layout(self, seed: int) -> None:
        """Place every body as layout ``seed`` of the task has it (then set qpos for the rest)."""
        if int(seed) == self.seed:
            return
        self.seed = int(seed)
        self._set_layout_fields()
        mujoco.mj_kinematics(self.model, self.data)
        self._update(self.frames)

    def _set_layout_fields(self) -> None:
        for field, values in zip(LAYOUT_FIELDS, layout_poses(self.task, self.seed)):
            getattr(self.model, field)[:] = values

    def set_qpos(self, qpos: np.ndarray) -> None:
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        self._update(self.moving)

    def _update(self, bodies: Sequence[int] | dict[int, viser.FrameHandle]) -> None:
        with self.server.atomic():
            for body in bodies:
                self.frames[body].position = self.data.xpos[body]
                self.frames[body].wxyz = self.data.xquat[body]


def _server(host: str, port: int) -> viser.ViserServer:
    server = viser.ViserServer(host=host, port=port, verbose=False)
    server.scene.set_up_direction("+z")
    server.initial_camera.position = CAMERA_POSITION
    server.initial_camera.look_at = CAMERA_LOOK_AT
    return server


class RolloutViewer:
    """Live viewer of recorded episodes; ``predicted[i][t]`` (K, 3) draws a predicted path at step t
    (by default the ``predicted_path`` a policy rollout file stores, if any)."""

    def __init__(self, episodes: str | Path | Sequence[str | Path], host: str = "127.0.0.1", port: int = 8080,
                 predicted: Sequence[Sequence[np.ndarray] | None] | None = None) -> None:
        if isinstance(episodes, (str, Path)):            # one file, or a folder of them (evaluate --rollouts DIR)
            one = Path(episodes)
            episodes = sorted(one.glob("*.npz")) if one.is_dir() else [one]
            if not episodes:
                raise ValueError(f"folder {one} holds no episode files (*.npz)")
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
        self.images = {cam: gui.add_image(first[cam][0], label=cam) for cam in episode_cameras(first)}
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

    def _scene(self, task: str, seed: int | None = None) -> _Scene:
        """The scene of ``task``, at layout ``seed`` if given."""
        if task not in self._scenes:
            if self._scenes:                       # another task's model: clear the 3D scene first
                self.server.scene.reset()
            self._scenes = {task: _Scene(self.server, task, 0 if seed is None else seed)}
        scene = self._scenes[task]
        if seed is not None:
            scene.set_layout(seed)
        return scene

    def select(self, index: int) -> None:
        """Show episode ``index`` from its first step."""
        with self._lock:
            self.current = index
            ep = self.episodes[index]
            self._scene(str(ep["task"]), int(ep["seed"]))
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
            for cam, handle in self.images.items():
                if cam in ep:
                    handle.image = ep[cam][t]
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
        scene = _Scene(server, str(ep["task"]), int(ep["seed"]))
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
