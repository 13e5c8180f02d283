"""Laser range finder specifications (angles, rates, range limits, noise) from YAML."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from models.loader import catalogue, model_doc, read_yaml, resolve


@dataclass(frozen=True)
class RangeNoise:
    """Range noise model of one scanner; ranges in m."""

    range_sigma: float = 0.01  # 1-sigma Gaussian noise
    range_bias: float = 0.0  # systematic offset
    quantization: float = 0.0  # range resolution, 0 for none
    mixed_pixel_prob: float = 0.0  # probability of a mixed return for a beam straddling an edge
    mixed_pixel_min_gap: float = 0.05  # depth step (m) above which a straddling beam may mix
    dropout_prob: float = 0.0  # probability of a no-return beam on a valid target

    @staticmethod
    def off() -> RangeNoise:
        return RangeNoise(0.0, 0.0, 0.0, 0.0, 0.05, 0.0)


@dataclass(frozen=True)
class ScannerSpec:
    """A 2D LRF in the sensor_msgs/LaserScan convention: beam i points at
    angle_min + i * angle_increment (rad, counter-clockwise from x_L)."""

    name: str
    angle_min: float
    angle_increment: float
    num_beams: int
    scan_rate_hz: float
    range_min: float
    range_max: float
    beam_divergence: float
    noise: RangeNoise
    description: str = ""
    source: str = ""

    @property
    def angle_max(self) -> float:
        return self.angle_min + (self.num_beams - 1) * self.angle_increment

    @property
    def scan_period(self) -> float:
        return 1.0 / self.scan_rate_hz

    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(self.num_beams)

    def with_noise(self, noise: RangeNoise) -> ScannerSpec:
        d = asdict(self)
        d["noise"] = noise
        return ScannerSpec(**d)

    def as_dict(self) -> dict:
        return asdict(self)


SCANNER_KEYS = ("name", "aliases", "description", "source", "angle_min", "angle_increment",
                "num_beams", "scan_rate_hz", "range_min", "range_max", "beam_divergence", "noise")
MAX_BEAMS = 100_000


def scanner_from_dict(d: dict, where: str = "scanner") -> ScannerSpec:
    """Build a ScannerSpec from the YAML schema of ``models/data/scanners`` (ModelError naming
    the file, line, field, value and rule of the first bad value)."""
    f = model_doc(d, where).mapping(SCANNER_KEYS)
    nf = f.get("noise", {}).mapping(RangeNoise.__dataclass_fields__)
    noise = RangeNoise(**{
        k: nf.get(k, getattr(RangeNoise, k)).num(ge=0 if k != "range_bias" else None,
                                                 le=1 if k.endswith("_prob") else None, unit=u)
        for k, u in (("range_sigma", "m"), ("range_bias", "m"), ("quantization", "m"),
                     ("mixed_pixel_prob", ""), ("mixed_pixel_min_gap", "m"),
                     ("dropout_prob", ""))})
    inc = f["angle_increment"].num(gt=0, le=np.pi, unit="rad")
    n = f["num_beams"].int(ge=2, le=MAX_BEAMS)
    if (n - 1) * inc > 2 * np.pi + 1e-9:
        f["num_beams"].fail(f"{n} beams of {inc:g} rad span more than a full turn")
    r_min = f["range_min"].num(ge=0, unit="m")
    r_max = f["range_max"].num(gt=r_min, unit="m")
    if f.has("aliases"):
        [a.str(100) for a in f["aliases"].seq()]
    return ScannerSpec(
        name=f["name"].str(100), angle_min=f["angle_min"].num(ge=-2 * np.pi, le=2 * np.pi,
                                                              unit="rad"),
        angle_increment=inc, num_beams=n,
        scan_rate_hz=f["scan_rate_hz"].num(gt=0, le=1000, unit="Hz"),
        range_min=r_min, range_max=r_max,
        beam_divergence=f.get("beam_divergence", 0.0).num(ge=0, lt=np.pi / 2, unit="rad"),
        noise=noise, description=f.get("description", "").text(),
        source=f.get("source", "").text())


def load_scanner(name: str) -> ScannerSpec:
    """Load a scanner by name or alias ('s300', 'nanoscan3', 'ust-10lx') or YAML path."""
    return scanner_from_dict(read_yaml(resolve("scanners", name)), where=name)


def scanner_names() -> list[str]:
    return sorted(catalogue("scanners"))
