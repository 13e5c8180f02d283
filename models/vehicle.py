"""Forklift (vehicle) specifications from YAML: geometry, mass, steer, speed and tire data.

Vehicle frame V: origin at the rear (steered) wheel centre, x forward towards the forks, y left,
yaw counter-clockwise. Lengths in m, angles in rad, masses in kg, times in s.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from models.loader import catalogue, model_doc, read_yaml, resolve

GRAVITY = 9.81  # m/s^2


@dataclass(frozen=True)
class ForkSpec:
    """The two fork blades, symmetric about x_V; all in m."""

    heel_x: float  # x_V of the fork face (blade root)
    length: float  # blade length; tips at heel_x + length
    width: float
    thickness: float
    spacing: float  # centre-to-centre distance of the blades

    @property
    def tip_x(self) -> float:
        return self.heel_x + self.length


@dataclass(frozen=True)
class TireSpec:
    """Lateral Pacejka Magic Formula coefficients (D = mu * Fz) and relaxation length (m)."""

    B: float
    C: float
    mu: float
    E: float
    relaxation_length: float

    def lateral_force(self, alpha: float | np.ndarray, fz: float | np.ndarray) -> np.ndarray:
        """Steady-state lateral force (N) for slip angle alpha (rad) and normal load fz (N)."""
        ba = self.B * np.asarray(alpha, dtype=float)
        return self.mu * np.asarray(fz) * np.sin(
            self.C * np.arctan(ba - self.E * (ba - np.arctan(ba))))


@dataclass(frozen=True)
class VehicleSpec:
    """A three-wheel rear-steered forklift: one steered rear wheel, two fixed driven front ones."""

    name: str
    mass: float  # kg
    yaw_inertia: float  # kg m^2 about the CoM
    com_x: float  # m, CoM ahead of the rear wheel (on the centre line)
    com_height: float  # m
    wheelbase: float  # m, rear wheel to front axle
    front_track: float  # m
    forks: ForkSpec
    body_outline: tuple[tuple[float, float], ...]  # polygon in V (m), counter-clockwise
    delta_max: float  # rad
    steer_rate_max: float  # rad/s
    tau_delta: float  # s
    speed_max: float  # m/s
    docking_speed_max: float  # m/s
    accel_max: float  # m/s^2
    decel_max: float  # m/s^2
    lateral_accel_max: float  # m/s^2
    tires: TireSpec
    description: str = ""
    source: str = ""

    def fork_polygons(self) -> list[np.ndarray]:
        """The two fork blades as plan rectangles (4, 2) in V (m), counter-clockwise."""
        f = self.forks
        out = []
        for side in (-1.0, 1.0):
            yc = side * f.spacing / 2
            out.append(np.array([[f.heel_x, yc - f.width / 2], [f.tip_x, yc - f.width / 2],
                                 [f.tip_x, yc + f.width / 2], [f.heel_x, yc + f.width / 2]]))
        return out

    @property
    def static_loads(self) -> tuple[float, float]:
        """Static normal loads (N): rear wheel, and each front wheel."""
        w = self.mass * GRAVITY
        front = w * self.com_x / self.wheelbase
        return w - front, front / 2.0

    @property
    def traction_force_max(self) -> float:
        """Largest forward drive force (N): acceleration limit and front-wheel friction."""
        return min(self.mass * self.accel_max, self.tires.mu * 2.0 * self.static_loads[1])

    @property
    def brake_force_max(self) -> float:
        """Largest braking force magnitude (N)."""
        return min(self.mass * self.decel_max, self.tires.mu * self.mass * GRAVITY)

    def as_dict(self) -> dict:
        return asdict(self)


VEHICLE_KEYS = ("name", "aliases", "description", "source", "mass", "yaw_inertia", "com_x",
                "com_height", "wheelbase", "front_track", "forks", "body_outline", "steer",
                "longitudinal", "tires")
_M = "m"


def _pos(f, key: str, unit: str, le: float = 1e6) -> float:
    return f[key].num(gt=0, le=le, unit=unit)


def vehicle_from_dict(d: dict, where: str = "vehicle") -> VehicleSpec:
    """Build a :class:`VehicleSpec` from the mapping of a vehicle YAML file (ModelError naming
    the file, line, field, value and rule of the first bad value)."""
    f = model_doc(d, where).mapping(VEHICLE_KEYS)
    fd = f["forks"].mapping(("heel_x", "length", "width", "thickness", "spacing"))
    sd = f["steer"].mapping(("delta_max", "rate_max", "tau"))
    ld = f["longitudinal"].mapping(("speed_max", "docking_speed_max", "accel_max",
                                    "decel_max", "lateral_accel_max"))
    td = f["tires"].mapping(("B", "C", "mu", "E", "relaxation_length"))
    forks = ForkSpec(*(_pos(fd, k, _M, 100.0)
                       for k in ("heel_x", "length", "width", "thickness", "spacing")))
    tires = TireSpec(B=_pos(td, "B", "1/rad"), C=_pos(td, "C", ""), mu=_pos(td, "mu", "", 10.0),
                     E=td["E"].num(ge=-100, lt=1.0),
                     relaxation_length=_pos(td, "relaxation_length", _M, 100.0))
    outline = tuple(p.vec(2, ge=-100, le=100, unit=_M)
                    for p in f["body_outline"].seq(min_len=3, max_len=1000))
    wheelbase = _pos(f, "wheelbase", _M, 100.0)
    com_x = f["com_x"].num(gt=0, lt=wheelbase, unit="m, between the rear wheel and the front "
                                                     "axle")
    if forks.heel_x <= wheelbase:
        fd["heel_x"].fail(f"must be ahead of the front axle (> wheelbase {wheelbase:g} m)")
    speed_max = _pos(ld, "speed_max", "m/s", 100.0)
    if f.has("aliases"):
        [a.str(100) for a in f["aliases"].seq()]
    return VehicleSpec(
        name=f["name"].str(100), mass=_pos(f, "mass", "kg"),
        yaw_inertia=_pos(f, "yaw_inertia", "kg m^2"), com_x=com_x,
        com_height=_pos(f, "com_height", _M, 100.0), wheelbase=wheelbase,
        front_track=_pos(f, "front_track", _M, 100.0), forks=forks, body_outline=outline,
        delta_max=sd["delta_max"].num(gt=0, lt=np.pi / 2, unit="rad"),
        steer_rate_max=_pos(sd, "rate_max", "rad/s", 100.0),
        tau_delta=_pos(sd, "tau", "s", 100.0), speed_max=speed_max,
        docking_speed_max=ld["docking_speed_max"].num(gt=0, le=speed_max,
                                                      unit="m/s, at most speed_max"),
        accel_max=_pos(ld, "accel_max", "m/s^2", 100.0),
        decel_max=_pos(ld, "decel_max", "m/s^2", 100.0),
        lateral_accel_max=_pos(ld, "lateral_accel_max", "m/s^2", 100.0),
        tires=tires, description=f.get("description", "").text(),
        source=f.get("source", "").text())


def load_vehicle(name: str) -> VehicleSpec:
    """Load a vehicle by name or alias ('reference-forklift', 'forklift') or YAML path."""
    return vehicle_from_dict(read_yaml(resolve("vehicles", name)), where=name)


def vehicle_names() -> list[str]:
    return sorted(catalogue("vehicles"))
