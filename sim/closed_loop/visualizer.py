"""Meshcat view of the closed loop (Drake's built-in ``pydrake.geometry.Meshcat``).

Scene tree (paths are stable: the browser test looks for them):

* ``/scene/pallets/<i>/<part>`` and ``/scene/obstacles/<i>/<j>`` -- the world's solids;
* ``/forklift`` (pose X_WV) with ``body``, ``mast``, ``forks/left|right``, ``wheels/rear``
  (turned by delta), ``wheels/front_left|front_right`` and ``laser``;
* ``/perception/scans/<k>`` -- laser points (W) of every ``scan_every``-th scan, each visible
  until the next one; ``/perception/detected`` -- the filtered pallet pose (blue, X_WO X_OP with
  O = W at the start) against ``/perception/true`` (red), both as pocket-axis markers;
* ``/plan/<id>`` -- the rear-wheel path of each plan while it is the current one (green);
* ``/path`` -- the driven rear-wheel path (black);
* ``/target`` -- the target pallet's marker (a green halo around it, a pin and a "TARGET"
  sign above it: the other pallets have none); ``/contact`` -- a red ball and pole where a
  contact ended the run;
* ``/forklift/phase/<phase>`` -- a lamp and a sign with the phase's name above the mast, one
  colour per controller phase, only the current one shown;
* ``/Cameras/default/rotated/<object>/rlpf/readout`` -- the readout fixed in the view.

The readout (time, phase, plan T and J, last re-plan, errors to the target, target,
contact) is text in the page. Drake's Meshcat has no text element (``SetObject`` takes
shapes, meshes and point clouds, ``SetProperty`` numbers and booleans; Drake issue 16486
suggests read-only controls for the simulation clock, issue 20884 asks for text textures),
so it is shown three ways:

* live, as read-only lines in Meshcat's control panel (:class:`PageReadout`: buttons whose
  names are the text: in the page's DOM, what the browser test reads), at 5 Hz;
* live, fixed at the top of the view (:class:`CameraHud`: an OBJ quad with the text drawn by
  OpenCV as its texture, under the camera's node so that meshcat.js makes it a child of the
  camera), at 2 Hz: seen without opening the panel; the signs are such textures too;
* in the replay, as an HTML overlay that :meth:`MeshcatVisualizer.save_html` adds to the
  page: Meshcat's recording holds transforms and properties only (no objects, no controls:
  ``StaticHtml`` drops them), so the readout rows are kept with their times and the
  overlay shows the row of the animation's time.

Transforms and visibilities are recorded (``start_recording``/``finish_recording``) so that
:meth:`save_html` writes a self-contained replay (``Meshcat.StaticHtml``); the phase lamps
and signs, the plans, the scans and the contact marker appear at their times in it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from pydrake.common import MemoryFile
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, Cylinder, InMemoryMesh, Mesh, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.perception import BaseField, Fields, PointCloud
from pydrake.systems.framework import LeafSystem

from docking.dynamics import DELTA, NX, PSI, X, Y
from models.frames import Pose2
from models.vehicle import VehicleSpec
from rlpf.laserscan import LaserScan
from sim.closed_loop.controller import PHASES, ControllerState, Phase
from sim.closed_loop.outcome import pallet_errors
from sim.closed_loop.pose_filter import PalletEstimate
from sim.world import Scene, Solid

FOREST = Rgba(0.1, 0.6, 0.2, 1.0)
TARGET_GREEN = Rgba(0.1, 0.85, 0.3, 1.0)
PHASE_COLORS = {Phase.APPROACH: (0.2, 0.5, 1.0), Phase.INSERT: (0.1, 0.8, 0.2),
                Phase.STOP: (1.0, 0.6, 0.0), Phase.BACKOFF: (0.9, 0.2, 0.9),
                Phase.DONE: (0.2, 0.9, 0.9), Phase.REFUSED: (0.9, 0.1, 0.1)}
READOUT_CHARS = 40  # longest readout line that fits the control panel's row (245 px)
READOUT_PERIOD = 0.2  # s of simulated time between readout refreshes (and phase changes)
HUD_PERIOD = 0.5  # s of simulated time between the view's text refreshes (each shows the
# text loaded at the one before: the browser has that long to decode its texture)


def fit(text: str, n: int = READOUT_CHARS) -> str:
    """``text`` shortened to ``n`` characters (an ellipsis marks the cut)."""
    return text if len(text) <= n else text[:n - 1] + "\u2026"


class PageReadout:
    """Lines of text in Meshcat's control panel, read-only: buttons whose names are the
    lines (their clicks are ignored). All lines are deleted and re-added together when one
    changes, so they keep their order at the end of the panel; a new readout of the same
    ``key`` on the same Meshcat takes over (and replaces) the lines of the previous one."""

    _shown: dict = {}  # (id(meshcat), key) -> lines on show

    def __init__(self, meshcat: Meshcat, key: str = "readout"):
        self.meshcat, self._key = meshcat, (id(meshcat), key)

    @property
    def lines(self) -> list[str]:
        return list(self._shown.get(self._key, []))

    def show(self, lines: list[str]) -> None:
        out: list[str] = []
        for line in lines:  # control names must be unique: pad a repeated line
            line = fit(line)
            while line in out:
                line += " "
            out.append(line)
        if out == self.lines:
            return
        self.clear()
        taken = set(self.meshcat.GetButtonNames()) | set(self.meshcat.GetSliderNames())
        out = [n for n in out if n not in taken]
        for name in out:
            self.meshcat.AddButton(name)
        self._shown[self._key] = out

    def clear(self) -> None:
        for name in self._shown.pop(self._key, []):
            self.meshcat.DeleteButton(name, strict=False)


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


def text_png(lines: list[str], rgb=(1.0, 1.0, 1.0), scale: float = 1.6,
             thick: int = 3) -> tuple[bytes, float]:
    """(PNG, width / height) of text lines drawn by OpenCV (Hershey simplex) in ``rgb`` on
    dark grey."""
    import cv2

    font, pad = cv2.FONT_HERSHEY_SIMPLEX, int(9 * scale)
    sizes = [cv2.getTextSize(t or " ", font, scale, thick) for t in lines]
    asc = max(h for (_, h), _ in sizes)
    step = asc + max(b for _, b in sizes) + pad // 2
    img = np.full((step * len(lines) + 2 * pad - pad // 2,
                   max(w for (w, _), _ in sizes) + 2 * pad, 3), 40, np.uint8)
    bgr = tuple(int(255 * c) for c in rgb[::-1])
    for i, t in enumerate(lines):
        cv2.putText(img, t, (pad, pad + asc + i * step), font, scale, bgr, thick, cv2.LINE_AA)
    return cv2.imencode(".png", img)[1].tobytes(), img.shape[1] / img.shape[0]


def _textured(name: str, png: bytes, verts: list[str], normals: list[str],
              faces: list[str]) -> Mesh:
    """An in-memory OBJ whose material shows the PNG unlit (emissive map: readable
    whatever the lights)."""
    obj = "\n".join([f"mtllib {name}.mtl", f"usemtl {name}", *verts,
                     "vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1", *normals, *faces, ""])
    mtl = f"newmtl {name}\nKa 0 0 0\nKd 0 0 0\nKs 0 0 0\nKe 1 1 1\nmap_Ke {name}.png\n"
    return Mesh(InMemoryMesh(mesh_file=MemoryFile(obj, ".obj", f"{name}.obj"),
                             supporting_files={
                                 f"{name}.mtl": MemoryFile(mtl, ".mtl", f"{name}.mtl"),
                                 f"{name}.png": MemoryFile(png, ".png", f"{name}.png")}))


def text_sign(text: str, height: float, rgb: tuple[float, float, float]) -> Mesh:
    """A two-sided upright sign: the text in ``rgb`` on dark grey, ``height`` m tall, in
    the sign's y-z plane centred on its origin, readable from -x (mirrored from +x)."""
    png, aspect = text_png([text], rgb)
    hw, hh = 0.5 * height * aspect, 0.5 * height
    # front (normal -x, read from -x: +y is the reader's right) and back (normal +x)
    return _textured("sign", png, [f"v 0 {hw} {-hh}", f"v 0 {-hw} {-hh}", f"v 0 {-hw} {hh}",
                                   f"v 0 {hw} {hh}"], ["vn -1 0 0", "vn 1 0 0"],
                     ["f 1/1/1 2/2/1 3/3/1 4/4/1", "f 2/1/2 1/2/2 4/3/2 3/4/2"])


# Objects under the node of Meshcat's camera object are children of the camera in
# meshcat.js's three.js scene: they stay fixed in the view (a HUD). Hidden in saved replays.
HUD_ROOT = "/Cameras/default/rotated/<object>/rlpf"
HUD_HALF_VIEW = 0.76  # m, half the height Meshcat's camera (75 deg field of view) sees 1 m
# ahead of it, where the HUD's text lies


class CameraHud:
    """Lines of text fixed at the top (or bottom) centre of the view: a textured quad 1 m
    ahead of Meshcat's camera. Two buffers: each :meth:`show` shows the text loaded by the
    previous call and loads the new one into the hidden buffer (the browser decodes its
    texture while the other is on show: no blank frame), so the text lags one call."""

    LINE = 0.04  # m of text line height at 1 m from the camera (about 1/38 of the view)

    def __init__(self, meshcat: Meshcat, name: str, top: bool = True):
        self.meshcat, self.path, self.top = meshcat, f"{HUD_ROOT}/{name}", top
        self._k = 0
        self._lines: list[str] | None = None
        meshcat.Delete(self.path)

    def _buf(self, k: int) -> str:
        return f"{self.path}/{'ab'[k % 2]}"

    def show(self, lines: list[str]) -> None:
        if lines == self._lines:
            return
        self._lines = list(lines)
        m, k = self.meshcat, self._k
        if k > 0:
            m.SetProperty(self._buf(k - 1), "visible", True)
        m.SetProperty(self._buf(k), "visible", False)
        png, aspect = text_png(lines, scale=0.8, thick=2)
        h = self.LINE * len(lines)
        w = h * aspect
        quad = [f"v {-w / 2} {-h / 2} 0", f"v {w / 2} {-h / 2} 0", f"v {w / 2} {h / 2} 0",
                f"v {-w / 2} {h / 2} 0"]
        m.SetObject(self._buf(k), _textured("hud", png, quad, ["vn 0 0 1"],
                                             ["f 1/1/1 2/2/1 3/3/1 4/4/1"]))
        y = (HUD_HALF_VIEW - 0.02 - h / 2) * (1.0 if self.top else -1.0)
        m.SetTransform(self._buf(k), RigidTransform([0.0, y, -1.0]))
        self._k += 1

    def flush(self) -> None:
        """Show the last text loaded now."""
        if self._k > 0:
            self.meshcat.SetProperty(self._buf(self._k - 1), "visible", True)
            self.meshcat.SetProperty(self._buf(self._k), "visible", False)


def target_marker(meshcat: Meshcat, X_WP: Pose2, length: float, width: float) -> None:
    """The target pallet's marker under /target: a translucent green halo around its
    footprint and a green pin (pole and ball) above its centre."""
    meshcat.Delete("/target")
    meshcat.SetObject("/target/halo", Box(length + 0.16, width + 0.16, 0.22),
                      Rgba(0.1, 0.85, 0.3, 0.3))
    meshcat.SetObject("/target/pole", Cylinder(0.025, 1.6), TARGET_GREEN)
    meshcat.SetTransform("/target/pole", RigidTransform([0.0, 0.0, 0.8]))
    meshcat.SetObject("/target/pin", Sphere(0.14), TARGET_GREEN)
    meshcat.SetTransform("/target/pin", RigidTransform([0.0, 0.0, 1.7]))
    meshcat.SetTransform("/target/halo", RigidTransform([0.0, 0.0, 0.11]))
    meshcat.SetObject("/target/sign", text_sign("TARGET", 0.45, (0.3, 1.0, 0.45)))
    meshcat.SetTransform("/target/sign", RigidTransform([0.0, 0.0, 2.1]))
    meshcat.SetTransform("/target", X3(X_WP @ Pose2(length / 2, 0.0, 0.0)))


def phase_lamps(meshcat: Meshcat, spec: VehicleSpec) -> None:
    """One lamp per phase above the mast (/forklift/phase/<phase>: a ball and a sign with
    the phase's name, readable from behind the truck), all hidden."""
    x = float(np.asarray(spec.body_outline)[:, 0].max())
    meshcat.SetTransform("/forklift/phase", RigidTransform([x, 0.0, 2.4]))
    for ph in PHASES:
        path = f"/forklift/phase/{ph}"
        meshcat.SetObject(f"{path}/lamp", Sphere(0.16), Rgba(*PHASE_COLORS[ph], 1.0))
        meshcat.SetObject(f"{path}/sign", text_sign(str(ph).upper(), 0.4, PHASE_COLORS[ph]))
        meshcat.SetTransform(f"{path}/sign", RigidTransform([0.0, 0.0, 0.4]))
        meshcat.SetProperty(path, "visible", False)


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
        self._state_port = self.DeclareVectorInputPort("plant_state", NX)
        self._scan_port = self.DeclareAbstractInputPort("scan", AbstractValue.Make(
            LaserScan(0.0, 0.01, 0.0, 1.0, np.full(2, np.inf))))
        self._estimate_port = self.DeclareAbstractInputPort(
            "pallet_estimate", AbstractValue.Make(PalletEstimate(np.zeros(3), np.eye(3))))
        self._status_port = self.DeclareAbstractInputPort(
            "controller_status", AbstractValue.Make(ControllerState()))
        self.DeclarePeriodicPublishEvent(1.0 / fps, 0.0, self._publish)
        self._recording = False
        self._keyed: set[str] = set()  # paths with a visibility key in the recording
        self.reset_drawing(scene, target, X_VL)

    def reset_drawing(self, scene: Scene, target: int | None, X_VL: Pose2) -> None:
        m = self.meshcat
        for p in ("/perception", "/plan", "/path", "/forklift", "/target"):
            m.Delete(p)
        draw_scene(m, scene)
        draw_forklift(m, self.spec, X_VL)
        phase_lamps(m, self.spec)
        axis_marker(m, "/perception/true", Rgba(0.85, 0.1, 0.1, 1.0))
        axis_marker(m, "/perception/detected", Rgba(0.1, 0.3, 0.95, 1.0))
        X_WP = scene.pallets[target].X_WP if target is not None else \
            scene.X_WL @ Pose2(3.5, 0.0, 0.0)
        m.SetTransform("/perception/true", X3(X_WP))
        self._X_WP = X_WP if target is not None else None
        if target is not None:
            pm = scene.pallets[target].model
            target_marker(m, X_WP, pm.length, pm.width)
            self._target_text = (f"target: pallet {target} ({scene.pallets[target].model_name})"
                                 ", green pin")
        else:
            self._target_text = "target: none named"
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
        self._phase: Phase | None = None
        self._contact_lines = ["contact: none"]
        self._last_lines: list[str] = []
        self._t_last = 0.0
        self._readout = PageReadout(m)
        self._hud = CameraHud(m, "readout")
        self._hud_t = -np.inf
        self._readout_t = -np.inf
        self.timeline: list[tuple[float, list[str]]] = []  # (t s, readout lines)

    # ------------------------------------------------------------------------- recording
    def start_recording(self) -> None:
        self.meshcat.StartRecording(frames_per_second=self.fps,
                                    set_visualizations_while_recording=True)
        self._recording = True
        self._keyed = set()

    def finish_recording(self) -> None:
        self._readout_t = self._hud_t = -np.inf  # the run's last state, whatever the periods
        self._show_readout(self._t_last, self._last_lines)
        self._hud.flush()
        if self._recording:
            self.meshcat.StopRecording()
            self.meshcat.PublishRecording()
            self._recording = False
        if len(self._path) > 1:
            self.meshcat.SetLine("/path", np.array(self._path).T, 2.0, Rgba(0, 0, 0, 1))

    def mark_contact(self, contact: dict) -> None:
        """A red marker (ball and pole) where the run ended in a contact (collision or wrong
        pallet), in the replay from the contact's time on, and a readout line naming it."""
        m, (x, y), t = self.meshcat, contact["where"], float(contact["time"])
        red = Rgba(1.0, 0.0, 0.0, 0.85)
        m.SetObject("/contact/ball", Sphere(0.12), red)
        m.SetObject("/contact/pole", Cylinder(0.02, 2.0), red)
        m.SetTransform("/contact/pole", RigidTransform([0.0, 0.0, 1.0]))
        m.SetTransform("/contact", RigidTransform([x, y, 0.3]))
        self._visible("/contact", True, t)
        what = "WRONG PALLET" if contact.get("kind") == "wrong_pallet" else "CONTACT"
        self._contact_lines = [f"{what} at {t:.2f} s: {contact['part']}",
                               f"  into {contact['object']}"]
        self._readout_t = self._hud_t = -np.inf
        self._show_readout(t, self._last_lines)
        self._hud.flush()

    def save_html(self, path: str | Path) -> Path:
        """Write the self-contained HTML replay of the current scene and recording, with the
        readout as an overlay following the animation's time."""
        path = Path(path)
        self.meshcat.SetProperty(HUD_ROOT, "visible", False)  # the overlay replaces it
        try:
            path.write_text(replay_html(self.meshcat.StaticHtml(), self.timeline))
        finally:
            self.meshcat.SetProperty(HUD_ROOT, "visible", True)
        return path

    # ------------------------------------------------------------------------- publishing
    def _tr(self, t: float) -> dict:
        return {"time_in_recording": t} if self._recording else {}

    def _visible(self, path: str, on: bool, t: float) -> None:
        """Show or hide ``path`` (recorded at t). A path's first key in the recording is
        preceded by a hidden key at 0: the animation holds a track's first value before
        it (a plan, scan, lamp or marker would show from the start)."""
        if self._recording and path not in self._keyed:
            self._keyed.add(path)
            if t > 0.0:
                self.meshcat.SetProperty(path, "visible", False, time_in_recording=0.0)
        self.meshcat.SetProperty(path, "visible", on, **self._tr(t))

    def _publish(self, context) -> None:
        m, t = self.meshcat, float(context.get_time())
        z = self._state_port.Eval(context)
        X_WV = Pose2(float(z[X]), float(z[Y]), float(z[PSI]))
        m.SetTransform("/forklift", X3(X_WV), **self._tr(t))
        m.SetTransform("/forklift/wheels/rear", RigidTransform(
            RotationMatrix.MakeZRotation(float(z[DELTA])), [0.0, 0.0, 0.0]), **self._tr(t))
        self._path.append(np.array([z[X], z[Y], 0.01]))
        if len(self._path) % int(self.fps) == 2:
            m.SetLine("/path", np.array(self._path).T, 2.0, Rgba(0, 0, 0, 1))
        est: PalletEstimate = self._estimate_port.Eval(context)
        m.SetTransform("/perception/detected", X3(Pose2.from_array(est.mean)), **self._tr(t))
        scan: LaserScan = self._scan_port.Eval(context)
        if scan.meta.get("valid") and scan.stamp > self._last_scan:
            self._last_scan = scan.stamp
            self._scan_k += 1
            if self._scan_k % self.scan_every == 1 or self.scan_every == 1:
                self._draw_scan(scan, t)
        st: ControllerState = self._status_port.Eval(context)
        if st.phase != self._phase:
            if self._phase is not None:
                self._visible(f"/forklift/phase/{self._phase}", False, t)
            self._visible(f"/forklift/phase/{st.phase}", True, t)
            self._phase = st.phase
            self._readout_t = -np.inf
        self._show_readout(t, self.readout_lines(t, z, st))
        if st.plan_id != self._plan_id and st.traj is not None:
            self._plan_id = st.plan_id
            path = f"/plan/{st.plan_id}"
            xy = st.traj.path_xy()
            m.SetLine(path, np.c_[xy, np.full(len(xy), 0.02)].T, 3.0, FOREST)
            if self._shown_plan is not None:
                self._visible(self._shown_plan, False, t)
            self._visible(path, True, t)
            self._shown_plan = path

    def readout_lines(self, t: float, z: np.ndarray, st: ControllerState) -> list[str]:
        """The readout: time and phase, the running plan (T, time left, J, last re-plan's
        status), the fork centre line's errors to the target's pocket axis (true, lateral
        mm and heading deg), the target (the contact lines are added when shown)."""
        lines = [f"t {t:.2f} s | phase: {st.phase}"]
        last = st.results[-1][1] if st.results else None
        if st.traj is not None:
            tau = st.tau(t)
            J = st.traj.plan.cost.get("J", float("nan"))
            lines.append(f"plan #{st.plan_id}: T {st.traj.T:.2f} s "
                         f"({max(st.traj.T - tau, 0.0):.1f} left), J {J:.3f}")
        else:
            lines.append("plan: none yet")
        if last is not None:
            lines.append(f"last re-plan: {last['status']}" + (
                f", {last['iterations']} it" if last["iterations"] else ""))
        if self._X_WP is not None:
            lat, head, _ = pallet_errors(self.spec, self._X_WP, z)
            lines.append(f"error: lat {lat * 1e3:+.1f} mm, "
                         f"head {np.degrees(head):+.2f} deg")
        lines.append(self._target_text)
        return lines

    def _show_readout(self, t: float, lines: list[str]) -> None:
        """Refresh the page's readout (and the replay's rows) at READOUT_PERIOD."""
        self._last_lines, self._t_last = lines, max(self._t_last, t)
        if t < self._readout_t + READOUT_PERIOD - 1e-9:
            return
        self._readout_t = t
        lines = (lines or [self._target_text]) + self._contact_lines
        self._readout.show(lines)
        if t >= self._hud_t + HUD_PERIOD - 1e-9:
            self._hud.show(lines)
            self._hud_t = t
        if self._recording or not self.timeline:
            self.timeline.append((t, [fit(x) for x in lines]))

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


_OVERLAY = """
<div id="rlpf-readout" style="position:absolute; left:90px; top:6px; z-index:20;
 background:rgba(20,20,20,0.75); color:#fff; font:13px/1.4 monospace; padding:6px 10px;
 white-space:pre; pointer-events:none; border-radius:4px"></div>
<script>
(function () {
  const rows = %s;  // [t s, [lines]] of the readout, in time order
  const el = document.getElementById("rlpf-readout");
  function now() {  // the animation's time (0 before one is loaded)
    try {
      const a = viewer.animator;
      return a.actions.length ? a.actions[0].time : (a.time || 0);
    } catch (e) { return 0; }
  }
  function show() {
    const t = now();
    let k = 0;
    while (k + 1 < rows.length && rows[k + 1][0] <= t + 1e-6) k++;
    const text = rows.length ? rows[k][1].join("\\n") : "";
    if (el.textContent !== text) el.textContent = text;
    el.dataset.time = rows.length ? rows[k][0].toFixed(2) : "";
  }
  setInterval(show, 100);
  show();
})();
</script>
"""


def replay_html(static_html: str, timeline: list[tuple[float, list[str]]]) -> str:
    """Meshcat's static page with the readout overlay (rows of ``timeline``) added."""
    rows = json.dumps([[round(t, 3), lines] for t, lines in
                       sorted(timeline, key=lambda r: r[0])])
    overlay = _OVERLAY % rows.replace("</", "<\\/")
    i = static_html.rfind("</body>")
    return (static_html[:i] + overlay + static_html[i:]) if i >= 0 else static_html + overlay
