"""MuJoCo rendering of the mock robot's four camera views from a planar pose.

The cameras come from ``sim.rig`` (one definition for every scene and for the geometry features);
a scene only needs a mocap body named ``robot``. Geoms in group ``HIDDEN_GROUP`` are not drawn
(the procedural worlds keep their unused parts there).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from configs.errors import UserError
from sim.rig import MOCK_CAMERAS, camera_quat

VIEW_CAMERAS = {"front": "cam_front", "left": "cam_left", "right": "cam_right", "back": "cam_back"}
#: Geoms in this group are neither rendered nor segmented.
HIDDEN_GROUP = 5


@dataclass(frozen=True)
class CameraSpec:
    """An extra camera on the robot body: position (m), orientation (w, x, y, z), vertical FOV (deg)."""

    name: str
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    fovy_deg: float


def default_scene_path() -> Path:
    return Path(str(resources.files("sim") / "scenes" / "room.xml"))


# Offscreen through EGL with Mesa's software renderer (osmesa crashed at exit with mujoco 4).
# Set at import, before anything imports mujoco: it reads the variable once.
os.environ.setdefault("MUJOCO_GL", "egl")


def _import_mujoco():
    try:
        import mujoco
    except ImportError:
        raise UserError("the mock robot renders with MuJoCo: pip install 'lastmeter[sim]'") from None
    return mujoco


def body_poses(scene: str | Path, names: tuple[str, ...]) -> dict[str, tuple[float, float, float]]:
    """Planar poses (x, y, yaw) of the named bodies as the scene places them, without rendering."""
    mujoco = _import_mujoco()
    try:
        model = mujoco.MjModel.from_xml_path(str(scene))
    except ValueError as exc:
        raise UserError(f"scene {scene} does not load: {str(exc).splitlines()[0]}") from None
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    out = {}
    for name in names:
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        if body < 0:
            raise UserError(f"scene {scene} has no body {name!r} (the world file's others)")
        w, _, _, z = data.xquat[body]
        out[name] = (float(data.xpos[body][0]), float(data.xpos[body][1]), float(2 * math.atan2(z, w)))
    return out


class SceneRenderer:
    """Renders the named views at a pose (x, y, yaw) of the robot body in the world."""

    def __init__(self, scene: str | Path | None = None, image_size: tuple[int, int] = (224, 224),
                 views: tuple[str, ...] = tuple(VIEW_CAMERAS), extra_cameras: tuple[CameraSpec, ...] = (),
                 body_poses: dict[str, tuple[float, float, float]] | None = None, target_body: str = "target",
                 others: tuple[str, ...] = ()) -> None:
        mujoco = _import_mujoco()
        self._mujoco = mujoco
        path = Path(scene) if scene else default_scene_path()
        if not path.is_file():
            raise UserError(f"scene file {path} does not exist: check --scene")
        try:
            spec = mujoco.MjSpec.from_file(str(path))
            body = spec.body("robot")
            if body is None:
                raise UserError(f"scene {path} has no mocap body named 'robot'")
            height, width = image_size
            for cam in MOCK_CAMERAS:  # MuJoCo's fovy is vertical: the rig's width over the image's aspect
                fovy = math.degrees(2 * math.atan(math.tan(math.radians(cam.hfov_deg) / 2) * height / width))
                name = VIEW_CAMERAS[cam.view]
                existing = spec.camera(name)
                if existing is not None:
                    spec.delete(existing)
                body.add_camera(name=name, pos=[cam.x_m, cam.y_m, cam.height_m], quat=list(camera_quat(cam)), fovy=fovy)
            for cam in extra_cameras:
                body.add_camera(name=cam.name, pos=list(cam.pos), quat=list(cam.quat), fovy=cam.fovy_deg)
            for name, (x, y, yaw) in (body_poses or {}).items():
                moved = spec.body(name)
                if moved is None:
                    raise UserError(f"scene {path} has no body {name!r} to place")
                moved.pos = [x, y, 0.0]
                moved.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT  # drop the XML's euler
                moved.quat = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
            self.model = spec.compile()
        except ValueError as exc:
            raise UserError(f"scene {path} does not load: {str(exc).splitlines()[0]}") from None
        self.data = mujoco.MjData(self.model)
        self.option = mujoco.MjvOption()
        self.option.geomgroup[HIDDEN_GROUP] = 0
        body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "robot")
        if body < 0 or self.model.body_mocapid[body] < 0:
            raise UserError(f"scene {path} has no mocap body named 'robot'")
        self._mocap = int(self.model.body_mocapid[body])
        self.views = views
        self._cameras = {}
        for view in views:
            name = VIEW_CAMERAS.get(view, view)
            cam = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, name)
            if cam < 0:
                raise UserError(f"scene {path} has no camera {name} for view {view}")
            self._cameras[view] = cam
        target = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, target_body)
        self.target_body = target
        self._target_geoms = np.flatnonzero(self.model.geom_bodyid == target) if target >= 0 else np.array([], int)
        # the target's category: the target and the scene's other objects of its kind (``others``)
        other_ids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name) for name in others]
        if any(i < 0 for i in other_ids):
            raise UserError(f"scene {path} has no body {others[other_ids.index(-1)]!r} among the target's others")
        self._category_geoms = np.flatnonzero(np.isin(self.model.geom_bodyid, [target, *other_ids]))
        height, width = image_size
        self.image_size = (height, width)
        try:
            self._renderer = mujoco.Renderer(self.model, height=height, width=width)
        except Exception as exc:  # EGL or GL missing
            raise UserError(
                f"MuJoCo cannot render offscreen ({type(exc).__name__}: {exc}): install the Debian "
                "packages libegl1 libegl-mesa0 libgl1-mesa-dri and keep MUJOCO_GL=egl"
            ) from None

    def set_pose(self, x: float, y: float, yaw: float) -> None:
        self.data.mocap_pos[self._mocap] = (x, y, 0.0)
        self.data.mocap_quat[self._mocap] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        self._mujoco.mj_kinematics(self.model, self.data)
        self._mujoco.mj_camlight(self.model, self.data)

    def render(self, x: float, y: float, yaw: float) -> dict[str, np.ndarray]:
        """RGB uint8 (H, W, 3) image of each view at the pose."""
        self.set_pose(x, y, yaw)
        images = {}
        for view, cam in self._cameras.items():
            self._renderer.update_scene(self.data, camera=cam, scene_option=self.option)
            images[view] = self._renderer.render().copy()
        return images

    def body_pose(self, name: str) -> tuple[float, float, float]:
        """Planar pose (x, y, yaw) of a body as the scene places it."""
        mujoco = self._mujoco
        body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if body < 0:
            raise UserError(f"the scene has no body {name!r}")
        mujoco.mj_kinematics(self.model, self.data)
        x, y = self.data.xpos[body][:2]
        w, _, _, z = self.data.xquat[body]
        return float(x), float(y), float(2 * math.atan2(z, w))

    def footprints(self) -> list[dict]:
        """The room's plan: every box, cylinder and sphere of the scene seen from above (the robot
        and the floor left out), as ``{"shape", "x", "y", "yaw", "size", "rgba", "target"}``."""
        mujoco = self._mujoco
        mujoco.mj_kinematics(self.model, self.data)
        robot = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "robot")
        shapes = {int(mujoco.mjtGeom.mjGEOM_BOX): "box", int(mujoco.mjtGeom.mjGEOM_CYLINDER): "circle",
                  int(mujoco.mjtGeom.mjGEOM_SPHERE): "circle", int(mujoco.mjtGeom.mjGEOM_CAPSULE): "circle"}
        out = []
        for geom in range(self.model.ngeom):
            shape = shapes.get(int(self.model.geom_type[geom]))
            body = int(self.model.geom_bodyid[geom])
            if shape is None or (robot >= 0 and (body == robot or int(self.model.body_rootid[body]) == robot)):
                continue
            matrix = self.data.geom_xmat[geom].reshape(3, 3)
            size = self.model.geom_size[geom]
            out.append({"shape": shape, "x": float(self.data.geom_xpos[geom][0]), "y": float(self.data.geom_xpos[geom][1]),
                        "yaw": float(math.atan2(matrix[1, 0], matrix[0, 0])),
                        "size": [float(size[0]), float(size[1] if shape == "box" else size[0])],
                        "rgba": [float(v) for v in self.model.geom_rgba[geom]],
                        "target": bool(np.isin(geom, self._target_geoms))})
        return out

    def target_mask(self, view: str, x: float, y: float, yaw: float, category: bool = False) -> np.ndarray:
        """Boolean mask of the target's pixels in one view at a pose (MuJoCo segmentation); with
        ``category``, of every object of its kind (the target and the renderer's ``others``)."""
        mujoco = self._mujoco
        self.set_pose(x, y, yaw)
        self._renderer.enable_segmentation_rendering()
        try:
            self._renderer.update_scene(self.data, camera=self._cameras[view], scene_option=self.option)
            seg = self._renderer.render()
        finally:
            self._renderer.disable_segmentation_rendering()
        geoms = self._category_geoms if category else self._target_geoms
        return (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & np.isin(seg[..., 0], geoms)

    def render_with_masks(self, x: float, y: float, yaw: float,
                          category: bool = False) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Each view's RGB image and the target's boolean mask (``category``: of every object of
        its kind) at a pose (segmenter data and scoring)."""
        images = self.render(x, y, yaw)
        return images, {view: self.target_mask(view, x, y, yaw, category) for view in self._cameras}

    def close(self) -> None:
        self._renderer.close()
