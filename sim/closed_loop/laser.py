"""The 2D laser on the truck: a periodic unrestricted update at the scan rate holds the last
abstract :class:`rlpf.laserscan.LaserScan`, cast from the plant's true pose in the Scene.

Mounting ``X_VL`` (default :func:`default_X_VL`): on the centre line between the fork heels,
x_L forward, at the scene's laser height (0.06 m, the block sections RLPF matches), 4 cm behind
the fork faces (x_V = heel_x - 0.04); the fork blades are not in the laser's world (they are
below/beside its beams in this model). The scan's ``meta`` carries the odometry pose X_OV at the
scan time (a tf lookup at the stamp), the true X_WL and each beam's object id (for drawing).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from docking.dynamics import NX, PSI, X, Y
from models.frames import Pose2
from models.scanner import ScannerSpec
from models.vehicle import VehicleSpec
from rlpf.laserscan import LaserScan
from sim.closed_loop.noise import RngState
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
                 noise: bool = True, faults=None, scene_at=None, target: int | None = None):
        """``faults``: a :class:`sim.closed_loop.faults.FaultPlan` (dropouts, dead sector,
        delay, ghost returns near the pallet ``target``); ``scene_at(t)``: the world at t
        (a world that changes during the run), else ``scene``."""
        super().__init__()
        self.set_name("laser")
        self.scene, self.spec, self.X_VL, self.noise = scene, spec, X_VL, noise
        self.faults, self.scene_at, self.target = faults, scene_at, target
        self._angles = spec.angles()
        # scans captured but not yet published (a delayed laser), oldest first
        self._queue = self.DeclareAbstractState(AbstractValue.Make(()))
        self._z_port = self.DeclareVectorInputPort("plant_state", NX)
        self._pose_port = self.DeclareVectorInputPort("X_OV", 3)
        # the noise generator is state: a fresh Context starts from the seed
        self._rng = self.DeclareAbstractState(AbstractValue.Make(
            RngState.seeded([seed, 0x1A5E])))
        self._scan_index = self.DeclareAbstractState(AbstractValue.Make(empty_scan(spec)))
        self.DeclarePeriodicUnrestrictedUpdateEvent(spec.scan_period, 0.0, self._update)
        if faults is not None and faults.delay > 0:  # each scan published ``delay`` late
            self.DeclarePeriodicUnrestrictedUpdateEvent(spec.scan_period, faults.delay,
                                                        self._publish_delayed)
        self.DeclareStateOutputPort("scan", self._scan_index)
        self.count = 0

    def _update(self, context, state) -> None:
        t = float(context.get_time())
        f = self.faults
        if f is not None and f.scan_lost(t):
            return  # a dropout burst: nothing published
        z = self._z_port.Eval(context)
        X_OV = self._pose_port.Eval(context)
        X_WL = Pose2(float(z[X]), float(z[Y]), float(z[PSI])) @ self.X_VL
        rng = context.get_abstract_state(int(self._rng)).get_value().generator()
        scene = self.scene if self.scene_at is None else self.scene_at(t)
        r, ids = scene.scan(self.spec, rng, self.noise, X_WL=X_WL)
        if f is not None:
            tgt = (scene.pallets[self.target].X_WP @ np.array([0.6, 0.0])
                   if self.target is not None else None)
            r = f.apply_to_ranges(r, self._angles, X_WL, tgt, rng)
        state.get_mutable_abstract_state(int(self._rng)).set_value(RngState.of(rng))
        scan = LaserScan.from_spec(self.spec, r, stamp=t,
                                   meta={"valid": True, "X_OV": np.array(X_OV, dtype=float),
                                         "X_WL": X_WL.to_array(), "ids": ids})
        if f is not None and f.delay > 0:  # held until _publish_delayed
            queue = context.get_abstract_state(int(self._queue)).get_value()
            keep = tuple(q for q in queue if q.stamp > t - f.delay - self.spec.scan_period)
            state.get_mutable_abstract_state(int(self._queue)).set_value(keep + (scan,))
        else:
            state.get_mutable_abstract_state(int(self._scan_index)).set_value(scan)
        self.count += 1

    def _publish_delayed(self, context, state) -> None:
        """The newest captured scan that is ``delay`` old (a delayed laser's output)."""
        t = float(context.get_time())
        queue = context.get_abstract_state(int(self._queue)).get_value()
        ready = [q for q in queue if q.stamp <= t - self.faults.delay + 1e-9]
        if ready:
            state.get_mutable_abstract_state(int(self._scan_index)).set_value(ready[-1])
