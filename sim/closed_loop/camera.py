"""The optional camera on the truck: a periodic unrestricted update at its frame rate holds the
last image, rendered by ``sim.camera.CameraRenderer`` from the laser's true pose (the camera is
mounted on the laser at its calibrated X_LC)."""

from __future__ import annotations

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from docking.dynamics import NX, PSI, X, Y
from models.frames import Pose2
from sim.closed_loop.noise import RngState
from sim.world import Scene


class CameraSystem(LeafSystem):
    """Input ``plant_state`` (11, true); output ``image`` (abstract dict: 'image' RGB uint8
    (H, W, 3), 'stamp' s, 'X_WL'). Rate: the camera's ``frame_rate_hz`` (or ``rate_hz``)."""

    def __init__(self, scene: Scene, camera: str, X_VL: Pose2, seed: int = 0,
                 rate_hz: float | None = None, faults=None, scene_at=None):
        """``faults``: a :class:`sim.closed_loop.faults.FaultPlan` (image lost, black or
        saturated in its window); ``scene_at(t)``: the world at t, else ``scene``."""
        super().__init__()
        from sim.camera import CameraRenderer

        self.faults, self.scene_at = faults, scene_at

        self.set_name("camera")
        self.scene, self.X_VL = scene, X_VL
        self.renderer = CameraRenderer(camera)
        self.rate_hz = float(rate_hz or self.renderer.spec.frame_rate_hz)
        # the noise generator is state: a fresh Context starts from the seed
        self._rng = self.DeclareAbstractState(AbstractValue.Make(RngState.seeded([seed, 0xCA])))
        self.DeclareVectorInputPort("plant_state", NX)
        self._img = self.DeclareAbstractState(AbstractValue.Make({}))
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / self.rate_hz, 0.0, self._update)
        self.DeclareStateOutputPort("image", self._img)
        self.count = 0

    def _update(self, context, state) -> None:
        z = self.get_input_port(0).Eval(context)
        X_WL = Pose2(float(z[X]), float(z[Y]), float(z[PSI])) @ self.X_VL
        scene = self.scene if self.scene_at is None else self.scene_at(context.get_time())
        rng = context.get_abstract_state(int(self._rng)).get_value().generator()
        img = self.renderer.render(scene, X_WL, rng=rng)
        state.get_mutable_abstract_state(int(self._rng)).set_value(RngState.of(rng))
        if self.faults is not None:
            img = self.faults.camera_image(img, float(context.get_time()))
            if img is None:  # lost: no image (perception on the laser alone)
                state.get_mutable_abstract_state(int(self._img)).set_value({})
                return
        state.get_mutable_abstract_state(int(self._img)).set_value(
            {"image": img, "stamp": float(context.get_time()), "X_WL": X_WL.to_array()})
        self.count += 1
