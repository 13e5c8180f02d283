"""Meshcat view of the closed loop (Drake's built-in ``pydrake.geometry.Meshcat``).

Scene tree (paths are stable: the browser test looks for them):

* ``/scene/pallets/<i>/<part>`` and ``/scene/obstacles/<i>/<j>`` -- the world's solids;
* ``/forklift`` (pose X_WV) with ``body``, ``mast``, ``forks/left|right``, ``wheels/rear``
  (turned by delta), ``wheels/front_left|front_right`` and ``laser``;
* ``/perception/scans/<k>`` -- laser points (W) of every ``scan_every``-th scan, each visible
  until the next one; ``/perception/detected`` -- the filtered pallet pose (blue, X_WO X_OP with
  O = W at the start) against ``/perception/true`` (red), both as pocket-axis markers;
* ``/plan/<id>`` -- the rear-wheel path of each plan while it is the current one (green);
* ``/path`` -- the driven rear-wheel path (black).

Transforms and visibilities are recorded (``start_recording``/``finish_recording``) so that
:meth:`save_html` writes a self-contained replay (``Meshcat.StaticHtml``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, Cylinder, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.perception import BaseField, Fields, PointCloud
from pydrake.systems.framework import LeafSystem

from docking.dynamics import DELTA, NX, PSI, X, Y
from models.frames import Pose2
from models.vehicle import VehicleSpec
from rlpf.laserscan import LaserScan
from sim.closed_loop.controller import ControllerState
from sim.closed_loop.pose_filter import PalletEstimate
from sim.world import Scene, Solid

FOREST = Rgba(0.1, 0.6, 0.2, 1.0)


def X3(pose: Pose2, z: float = 0.0) -> RigidTransform:
    """A planar pose lifted to 3D at height z (m)."""
    return RigidTransform(RotationMatrix.MakeZRotation(pose.yaw), [pose.x, pose.y, z])


def draw_solid(meshcat: Meshcat, path: str, s: Solid, alpha: float = 1.0) -> None:
    rgba = Rgba(*s.color_rgb, alpha)
    if s.shape == "box":
        meshcat.SetObject(path, Box(*s.size), rgba)
    else:
        meshcat.SetObject(path, Cylinder(s.size[0], s.size[2]), rgba)
    meshcat.SetTransform(path, X3(s.X_WS, s.z0 + s.size[2] / 2))


def draw_scene(meshcat: Meshcat, scene: Scene) -> None:
    """Every pallet part and obstacle solid, under /scene."""
    meshcat.Delete("/scene")
    for i, p in enumerate(scene.pallets):
        for j, s in enumerate(p.solids()):
            draw_solid(meshcat, f"/scene/pallets/{i}/{j}", s)
    for i, o in enumerate(scene.obstacles):
        for j, s in enumerate(o.solids):
            draw_solid(meshcat, f"/scene/obstacles/{i}/{j}", s,
                       0.35 if o.kind == "wall" else 1.0)


def draw_forklift(meshcat: Meshcat, spec: VehicleSpec, X_VL: Pose2) -> None:
    """The truck under /forklift (in V)."""
    body = np.asarray(spec.body_outline)
    x0, x1 = float(body[:, 0].min()), float(body[:, 0].max())
    hw = float(body[:, 1].max())
    yellow, dark = Rgba(0.95, 0.75, 0.1, 1.0), Rgba(0.2, 0.2, 0.2, 1.0)
    meshcat.SetObject("/forklift/body", Box(x1 - x0, 2 * hw, 1.0), yellow)
    meshcat.SetTransform("/forklift/body", RigidTransform([(x0 + x1) / 2, 0.0, 0.6]))
    meshcat.SetObject("/forklift/mast", Box(0.06, 0.8, 2.2), dark)
    meshcat.SetTransform("/forklift/mast", RigidTransform([x1 + 0.0, 0.0, 1.1]))
    f = spec.forks
    for name, side in (("left", 1.0), ("right", -1.0)):
        path = f"/forklift/forks/{name}"
        meshcat.SetObject(path, Box(f.length, f.width, f.thickness), dark)
        meshcat.SetTransform(path, RigidTransform([f.heel_x + f.length / 2,
                                                   side * f.spacing / 2, 0.045]))
    wheel = Cylinder(0.2, 0.15)
    roll = RotationMatrix(RollPitchYaw(np.pi / 2, 0.0, 0.0))
    meshcat.SetObject("/forklift/wheels/rear/tire", wheel, dark)
    meshcat.SetTransform("/forklift/wheels/rear/tire", RigidTransform(roll, [0.0, 0.0, 0.2]))
    for name, side in (("front_left", 1.0), ("front_right", -1.0)):
        path = f"/forklift/wheels/{name}"
        meshcat.SetObject(path, wheel, dark)
        meshcat.SetTransform(path, RigidTransform(roll, [spec.wheelbase,
                                                         side * spec.front_track / 2, 0.2]))
    meshcat.SetObject("/forklift/laser", Cylinder(0.05, 0.08), Rgba(0.9, 0.9, 0.9, 1.0))
    meshcat.SetTransform("/forklift/laser", RigidTransform([X_VL.x, X_VL.y, 0.06]))


def axis_marker(meshcat: Meshcat, path: str, rgba: Rgba, length: float = 1.4) -> None:
    """A pocket-axis marker: a line along x_P from the face, a ball at the face centre."""
    meshcat.SetLine(f"{path}/axis", np.array([[-0.3, 0.0, 0.12], [length, 0.0, 0.12]]).T,
                    3.0, rgba)
    meshcat.SetObject(f"{path}/origin", Sphere(0.03), rgba)
    meshcat.SetTransform(f"{path}/origin", RigidTransform([0.0, 0.0, 0.12]))


class MeshcatVisualizer(LeafSystem):
    """Input ports ``plant_state`` (11, true), ``scan`` (abstract LaserScan),
    ``pallet_estimate`` (abstract PalletEstimate), ``controller_status`` (abstract
    ControllerState); periodic publish at ``fps``."""

    def __init__(self, meshcat: Meshcat, scene: Scene, spec: VehicleSpec, X_VL: Pose2,
                 target: int | None = 0, fps: float = 20.0, scan_every: int = 3):
        super().__init__()
        self.set_name("meshcat_visualizer")
        self.meshcat, self.scene, self.spec, self.fps = meshcat, scene, spec, fps
        self.scan_every = scan_every
        self.DeclareVectorInputPort("plant_state", NX)
        self.DeclareAbstractInputPort("scan", AbstractValue.Make(
            LaserScan(0.0, 0.01, 0.0, 1.0, np.full(2, np.inf))))
        self.DeclareAbstractInputPort("pallet_estimate", AbstractValue.Make(
            PalletEstimate(np.zeros(3), np.eye(3))))
        self.DeclareAbstractInputPort("controller_status", AbstractValue.Make(ControllerState()))
        self.DeclarePeriodicPublishEvent(1.0 / fps, 0.0, self._publish)
        self._recording = False
        self.reset_drawing(scene, target, X_VL)

    def reset_drawing(self, scene: Scene, target: int | None, X_VL: Pose2) -> None:
        m = self.meshcat
        for p in ("/perception", "/plan", "/path", "/forklift"):
            m.Delete(p)
        draw_scene(m, scene)
        draw_forklift(m, self.spec, X_VL)
        axis_marker(m, "/perception/true", Rgba(0.85, 0.1, 0.1, 1.0))
        axis_marker(m, "/perception/detected", Rgba(0.1, 0.3, 0.95, 1.0))
        X_WP = scene.pallets[target].X_WP if target is not None else \
            scene.X_WL @ Pose2(3.5, 0.0, 0.0)
        m.SetTransform("/perception/true", X3(X_WP))
        m.Delete("/contact")
        # look at the pallet from behind and above the start of the approach
        c = 0.5 * (X_WP.translation() + np.array([X_WP.x - 5.0, X_WP.y]))
        m.SetCameraPose(np.array([c[0] - 4.0, c[1] - 5.0, 6.0]), np.array([c[0], c[1], 0.0]))
        self._path: list[np.ndarray] = []
        self._last_scan = -np.inf
        self._scan_k = 0
        self._shown_scan: str | None = None
        self._plan_id = 0
        self._shown_plan: str | None = None

    # ------------------------------------------------------------------------- recording
    def start_recording(self) -> None:
        self.meshcat.StartRecording(frames_per_second=self.fps,
                                    set_visualizations_while_recording=True)
        self._recording = True

    def finish_recording(self) -> None:
        if self._recording:
            self.meshcat.StopRecording()
            self.meshcat.PublishRecording()
            self._recording = False
        if len(self._path) > 1:
            self.meshcat.SetLine("/path", np.array(self._path).T, 2.0, Rgba(0, 0, 0, 1))

    def mark_contact(self, contact: dict) -> None:
        """A red marker where the run ended in a contact (collision or wrong pallet)."""
        x, y = contact["where"]
        self.meshcat.SetObject("/contact", Sphere(0.12), Rgba(1.0, 0.0, 0.0, 0.8))
        self.meshcat.SetTransform("/contact", RigidTransform([x, y, 0.3]))

    def save_html(self, path: str | Path) -> Path:
        """Write the self-contained HTML replay of the current scene and recording."""
        path = Path(path)
        path.write_text(self.meshcat.StaticHtml())
        return path

    # ------------------------------------------------------------------------- publishing
    def _tr(self, t: float) -> dict:
        return {"time_in_recording": t} if self._recording else {}

    def _visible(self, path: str, on: bool, t: float) -> None:
        self.meshcat.SetProperty(path, "visible", on, **self._tr(t))

    def _publish(self, context) -> None:
        m, t = self.meshcat, float(context.get_time())
        z = self.get_input_port(0).Eval(context)
        X_WV = Pose2(float(z[X]), float(z[Y]), float(z[PSI]))
        m.SetTransform("/forklift", X3(X_WV), **self._tr(t))
        m.SetTransform("/forklift/wheels/rear", RigidTransform(
            RotationMatrix.MakeZRotation(float(z[DELTA])), [0.0, 0.0, 0.0]), **self._tr(t))
        self._path.append(np.array([z[X], z[Y], 0.01]))
        if len(self._path) % int(self.fps) == 2:
            m.SetLine("/path", np.array(self._path).T, 2.0, Rgba(0, 0, 0, 1))
        est: PalletEstimate = self.get_input_port(2).Eval(context)
        m.SetTransform("/perception/detected", X3(Pose2.from_array(est.mean)), **self._tr(t))
        scan: LaserScan = self.get_input_port(1).Eval(context)
        if scan.meta.get("valid") and scan.stamp > self._last_scan:
            self._last_scan = scan.stamp
            self._scan_k += 1
            if self._scan_k % self.scan_every == 1 or self.scan_every == 1:
                self._draw_scan(scan, t)
        st: ControllerState = self.get_input_port(3).Eval(context)
        if st.plan_id != self._plan_id and st.traj is not None:
            self._plan_id = st.plan_id
            path = f"/plan/{st.plan_id}"
            xy = st.traj.path_xy()
            m.SetLine(path, np.c_[xy, np.full(len(xy), 0.02)].T, 3.0, FOREST)
            if self._shown_plan is not None:
                self._visible(self._shown_plan, False, t)
            self._visible(path, True, t)
            self._shown_plan = path

    def _draw_scan(self, scan: LaserScan, t: float) -> None:
        pts_L, _ = scan.points()
        if not len(pts_L):
            return
        X_WL = Pose2.from_array(scan.meta["X_WL"])
        p_W = X_WL @ pts_L
        cloud = PointCloud(len(p_W), Fields(BaseField.kXYZs))
        cloud.mutable_xyzs()[:] = np.c_[p_W, np.full(len(p_W), 0.06)].T
        path = f"/perception/scans/{self._scan_k}"
        self.meshcat.SetObject(path, cloud, 0.03, Rgba(1.0, 0.1, 0.1, 1.0))
        if self._shown_scan is not None:
            self._visible(self._shown_scan, False, t)
        self._visible(path, True, t)
        self._shown_scan = path
