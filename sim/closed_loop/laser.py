"""The 2D laser on the truck: a periodic unrestricted update at the scan rate holds the last
abstract :class:`rlpf.laserscan.LaserScan`, cast from the plant's true pose in the Scene.

Mounting ``X_VL`` (default :func:`default_X_VL`): on the centre line between the fork heels,
x_L forward, at the scene's laser height (0.06 m, the block sections RLPF matches), 4 cm behind
the fork faces (x_V = heel_x - 0.04); the fork blades are not in the laser's world (they are
below/beside its beams in this model). The scan's ``meta`` carries the odometry pose X_OV at the
scan time (a tf lookup at the stamp), the true X_WL and each beam's object id (for drawing).
"""

from __future__ import annotations

import copy

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from docking.dynamics import NX, PSI, X, Y
from models.frames import Pose2
from models.scanner import ScannerSpec
from models.vehicle import VehicleSpec
from rlpf.laserscan import LaserScan
from sim.world import Scene


def default_X_VL(spec: VehicleSpec) -> Pose2:
    """Laser pose in V: between the fork heels, 4 cm behind the fork faces, looking forward."""
    return Pose2(spec.forks.heel_x - 0.04, 0.0, 0.0)


def empty_scan(spec: ScannerSpec, stamp: float = -1.0) -> LaserScan:
    """A scan with no return on any beam (before the first real one)."""
    return LaserScan.from_spec(spec, np.full(spec.num_beams, np.inf), stamp=max(stamp, 0.0),
                               meta={"valid": False})


class LaserSystem(LeafSystem):
    """Input ports ``plant_state`` (11, true, in W) and ``X_OV`` (3, odometry pose); output
    port ``scan`` (abstract LaserScan, held between scans). Rate: ``spec.scan_rate_hz``."""

    def __init__(self, scene: Scene, spec: ScannerSpec, X_VL: Pose2, seed: int = 0,
                 noise: bool = True):
        super().__init__()
        self.set_name("laser")
        self.scene, self.spec, self.X_VL, self.noise = scene, spec, X_VL, noise
        self._z_port = self.DeclareVectorInputPort("plant_state", NX)
        self._pose_port = self.DeclareVectorInputPort("X_OV", 3)
        # the noise generator is state: a fresh Context starts from the seed
        self._rng = self.DeclareAbstractState(AbstractValue.Make(
            np.random.default_rng([seed, 0x1A5E])))
        self._scan_index = self.DeclareAbstractState(AbstractValue.Make(empty_scan(spec)))
        self.DeclarePeriodicUnrestrictedUpdateEvent(spec.scan_period, 0.0, self._update)
        self.DeclareStateOutputPort("scan", self._scan_index)
        self.count = 0

    def _update(self, context, state) -> None:
        z = self._z_port.Eval(context)
        X_OV = self._pose_port.Eval(context)
        X_WL = Pose2(float(z[X]), float(z[Y]), float(z[PSI])) @ self.X_VL
        rng = copy.deepcopy(context.get_abstract_state(int(self._rng)).get_value())
        r, ids = self.scene.scan(self.spec, rng, self.noise, X_WL=X_WL)
        state.get_mutable_abstract_state(int(self._rng)).set_value(rng)
        scan = LaserScan.from_spec(self.spec, r, stamp=float(context.get_time()),
                                   meta={"valid": True, "X_OV": np.array(X_OV, dtype=float),
                                         "X_WL": X_WL.to_array(), "ids": ids})
        state.get_mutable_abstract_state(int(self._scan_index)).set_value(scan)
        self.count += 1
