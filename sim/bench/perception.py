"""``rlpf-dock bench perception``: accuracy, detection and speed of the RLPF laser pipeline.

1. The paper's Table 1 in simulation (point-to-point protocol: pallet fixed, laser moved in 4
   diagonal steps of 141.4 mm; pallets at 2, 3, 4 m and 0, 7.5, 15 deg; 45 outputs per variant).
2. RMS pose errors against the Cramer-Rao lower bound for the same noise and geometry.
3. Detection over random catalogue scenarios with the laser alone: correct, missed (and why),
   false positives; disturber clusters that pass 80% must be ambiguous, never accepted.
4. Time per scan, median and p99, per stage, S300 and nanoScan3, one and three pallets.
5. The as-built class (pallets from the families, tilted scan plane, blocked faces), on seeds
   looked at while tuning and on held-out seeds, for the S300 and the nanoScan3.
"""

from __future__ import annotations

import contextlib
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from models.frames import Pose2, wrap_angle
from models.pallet import load_pallet
from models.raycast import NO_HIT
from models.scanner import RangeNoise, load_scanner
from rlpf import kernels
from rlpf.config import FinderConfig
from rlpf.finder import ACCEPTED, AMBIGUOUS, PalletFinder
from rlpf.geometry import (
    model_segments_P,
    predicted_ranges,
    range_jacobian,
    silhouette_information,
)
from rlpf.laserscan import LaserScan
from sim.as_built import as_built_pallet
from sim.bench.common import pct, table, write_json
from sim.ground_truth import block_height_fraction, face_poses, visibility
from sim.scenarios import random_scenario
from sim.world import PalletInstance, Scene, box

PAPER_TABLE1 = {  # s, e_mean, e_max for X (mm), Y (mm), yaw (deg)
    "epal-maxtol-800": ("Standard max format", (3.9, -0.7, -10.4), (2.2, 1.2, 6.7),
                        (0.3, 0.006, -0.78)),
    "epal-800": ("Normal wood", (3.0, -2.0, -9.2), (2.9, 0.8, 5.9), (0.28, 0.10, 0.76)),
    "epal-blue-800": ("Normal blue", (2.1, -0.9, 4.9), (3.0, 1.4, 7.4), (0.27, 0.12, 0.67)),
}


def _signed_max(e: np.ndarray) -> float:
    return float(e[np.argmax(np.abs(e))]) if len(e) else float("nan")


def _best_match(res, X: Pose2, any_fit: bool = False):
    """The detection or claimed candidate (or, with any_fit, any fitted candidate) closest to
    the truth X (within 10 cm)."""
    best, dmin = None, 0.10
    for c in res.candidates:
        if (any_fit or c.status in (ACCEPTED, AMBIGUOUS)) and c.fit is not None:
            d = np.hypot(c.X_LP.x - X.x, c.X_LP.y - X.y)
            if d < dmin:
                best, dmin = c, d
    return best


def table1(sensor: str, quick: bool, seed: int) -> dict:
    spec = load_scanner(sensor)
    rng = np.random.default_rng(seed)
    out = {}
    rows = []
    for model, (label, px, py, pyaw) in PAPER_TABLE1.items():
        finder = PalletFinder([model], spec)
        errs, n_missing = [], 0
        for d in (2.0, 3.0, 4.0):
            for a in (0.0, 7.5, 15.0):
                X_WP = Pose2(d, 0.0, np.radians(a))
                for k in range(5):
                    X_WL = Pose2(0.1 * k, 0.1 * k, 0.0)  # 4 steps of 141.4 mm
                    sc = Scene("t1", [PalletInstance(model, X_WP)],
                               [box("wall", d + 3.0, 0, 0, 0.2, 12, 2)], X_WL=X_WL)
                    r, _ = sc.scan(spec, rng)
                    res = finder.find(LaserScan.from_spec(spec, r))
                    X = sc.X_LP(0)
                    c = _best_match(res, X)
                    if c is None:
                        n_missing += 1
                        continue
                    errs.append([1e3 * (c.X_LP.x - X.x), 1e3 * (c.X_LP.y - X.y),
                                 np.degrees(float(wrap_angle(c.X_LP.yaw - X.yaw)))])
        e = np.array(errs).reshape(-1, 3)
        s = e.std(axis=0, ddof=1) if len(e) > 1 else np.full(3, np.nan)
        m = e.mean(axis=0) if len(e) else np.full(3, np.nan)
        mx = [_signed_max(e[:, i]) for i in range(3)]
        rows.append([label, f"{len(e)}/45"] + [v for i in range(3) for v in (s[i], m[i], mx[i])])
        rows.append(["  paper", "45"] + [v for t in (px, py, pyaw) for v in t])
        out[model] = {"n": len(e), "missing": n_missing, "s": s.tolist(), "mean": m.tolist(),
                      "max": mx}
    table(f"Table 1 in simulation, {spec.name} (sigma {1e3 * spec.noise.range_sigma:.0f} mm, "
          f"{np.degrees(spec.angle_increment):.3f} deg, mixed pixels, dropouts)",
          ["variant", "n", "s_x mm", "mean", "max", "s_y mm", "mean", "max", "s_yaw deg",
           "mean", "max"], rows,
          "errors against ground truth; goal s_x, s_y <= 2 mm and s_yaw <= 0.15 deg")
    return out


def crlb(X_LP: Pose2, segs: np.ndarray, angles: np.ndarray, sigma: float) -> np.ndarray:
    """Cramer-Rao bound (3x3) of (x, y, yaw): the Fisher information of the ranges of the beams
    that hit the pallet at X_LP with Gaussian noise sigma (edge beams, where the range is not
    differentiable, excluded) plus that of the silhouette corners, whose bearings are only
    known to the beam spacing (see rlpf.geometry.silhouette_information)."""
    rh, hit = predicted_ranges(segs, X_LP, angles)
    d = float(np.median(np.diff(angles)))
    _, hl = predicted_ranges(segs, X_LP, angles - 0.25 * d)
    _, hr = predicted_ranges(segs, X_LP, angles + 0.25 * d)
    ok = (hit != NO_HIT) & (hl == hit) & (hr == hit)
    J = range_jacobian(segs, X_LP, angles[ok], hit[ok])
    return np.linalg.inv(J.T @ J / sigma**2 + silhouette_information(segs, X_LP, angles))


def cramer_rao(sensor: str, n: int, seed: int) -> dict:
    base = load_scanner(sensor)
    spec = base.with_noise(RangeNoise(base.noise.range_sigma, 0.0, 0.0, 0.0, 0.05, 0.0))
    rng = np.random.default_rng(seed)
    model = "epal-800"
    finder = PalletFinder([model], spec)
    segs = model_segments_P(load_pallet(model), finder.config.laser_height)
    errs, bounds, missing = [], [], 0
    for _ in range(n):
        X = Pose2(rng.uniform(2.0, 5.0), rng.uniform(-0.5, 0.5), np.radians(rng.uniform(-15, 15)))
        sc = Scene("crlb", [PalletInstance(model, X)], [box("wall", 8.0, 0, 0, 0.2, 12, 2)])
        r, _ = sc.scan(spec, rng)
        c = _best_match(finder.find(LaserScan.from_spec(spec, r)), X, any_fit=True)
        if c is None:
            missing += 1
            continue
        errs.append([c.X_LP.x - X.x, c.X_LP.y - X.y, float(wrap_angle(c.X_LP.yaw - X.yaw))])
        bounds.append(np.diag(crlb(X, segs, spec.angles(), spec.noise.range_sigma)))
    e, b = np.array(errs), np.array(bounds)
    rms = np.sqrt((e**2).mean(axis=0))
    rms_b = np.sqrt(b.mean(axis=0))
    ratio = np.sqrt(np.mean(e**2 / b, axis=0))  # RMS of the errors in units of their bound
    table(f"Accuracy against the Cramer-Rao bound, {spec.name}, Gaussian noise "
          f"{1e3 * spec.noise.range_sigma:.0f} mm only, {len(e)} poses at 2-5 m, +-15 deg "
          f"({missing} without a fit near the truth; fits rejected by the gates are included)",
          ["", "x mm", "y mm", "yaw deg"],
          [["RMS error", 1e3 * rms[0], 1e3 * rms[1], np.degrees(rms[2])],
           ["RMS CRLB", 1e3 * rms_b[0], 1e3 * rms_b[1], np.degrees(rms_b[2])],
           ["ratio", *ratio]],
          "ratio: RMS over the poses of error / sqrt(bound) of that pose; goal <= 1.25")
    return {"n": len(e), "missing": missing, "rms": rms.tolist(), "crlb": rms_b.tolist(),
            "ratio": ratio.tolist()}


def _miss_cause(sc: Scene, i: int, res, spec) -> str:
    """Why true pallet i of a nominal scene was not found (bench ``detection``)."""
    X = sc.X_LP(i)
    view = abs(float(wrap_angle(X.yaw - np.arctan2(X.y, X.x))))
    near = [c for c in res.candidates if c.X_LP is not None and np.hypot(
        c.X_LP.x - X.x, c.X_LP.y - X.y) < 0.15]
    if visibility(sc, i, spec) < 0.8:
        return "occluded (< 80% of its beams reach it): preventive miss"
    if near and near[0].status == AMBIGUOUS:
        return ("ambiguous: needs the camera (head-on, no depth evidence)"
                if "behind the entry face" in near[0].reason else
                "ambiguous: PCP 80-90%, needs the camera")
    if near:
        return "rejected: " + near[0].reason.split(":")[0].split("(")[0].split("%")[0]
    if view > np.radians(40):
        return "face too oblique"
    return "no candidate from Hough/template"


def _disturber_statuses(sc: Scene, res, faces) -> Counter:
    """Statuses of the candidates on disturber clusters that reach PCP 80 % (none may be
    accepted), away from every true face."""
    out = Counter()
    for o in sc.obstacles:
        if o.kind != "disturber":
            continue
        c_L = sc.X_WL.inverse() @ np.mean([q.X_WS.translation() for q in o.solids], axis=0)
        for c in res.candidates:
            if c.X_LP is not None and c.pcp is not None and c.pcp >= 0.8 and np.hypot(
                    *(c.X_LP.translation() - c_L)) < 0.6 and not any(
                    np.hypot(c.X_LP.x - X.x, c.X_LP.y - X.y) < 0.3 for _, X in faces):
                out[c.status] += 1
    return out


def _score_detections(dets, faces, counts: Counter, outliers: list) -> set:
    """Count a nominal scene's detections: correct (within 10 cm / 2 deg of a true face), a
    true pallet's pose outlier, or no pallet there. Returns the true pallets found."""
    found = set()
    for det in dets:
        ok = [i for i, X in faces if np.hypot(det.X_LP.x - X.x, det.X_LP.y - X.y)
              < 0.10 and abs(float(wrap_angle(det.X_LP.yaw - X.yaw))) < np.radians(2)]
        if ok:
            found.add(ok[0])
            counts["correct detections"] += 1
            continue
        near = [(np.hypot(det.X_LP.x - X.x, det.X_LP.y - X.y),
                 abs(float(wrap_angle(det.X_LP.yaw - X.yaw)))) for _, X in faces]
        d, a = min(near) if near else (np.inf, np.inf)
        if d < 0.3:
            counts["false positive: true pallet, pose error > 10 cm or 2 deg"] += 1
            outliers.append((1e3 * d, np.degrees(a),
                             1e3 * float(np.sqrt(det.covariance[0, 0])),
                             np.degrees(float(np.sqrt(det.covariance[2, 2])))))
        else:
            counts["false positive: no pallet there"] += 1
    return found


def detection(sensor: str, n: int, seed: int) -> dict:
    spec = load_scanner(sensor)
    finder = PalletFinder(["epal-800", "epal-1200", "gma-48x40-40"], spec)
    counts = Counter()
    miss_causes = Counter()
    disturber = Counter()
    by_class = Counter()
    outliers: list[tuple[float, float, float, float]] = []
    for k in range(n):
        sc = random_scenario(seed * 100003 + k, lighting=["normal"])
        r, _ = sc.scan(spec, np.random.default_rng([seed, k]))
        res = finder.find(LaserScan.from_spec(spec, r))
        faces = [(i, X) for i in range(len(sc.pallets)) for X in face_poses(sc, i)]
        found = _score_detections(res.detections, faces, counts, outliers)
        counts["pallets found"] += len(found)
        coarse = set()  # pallets reported coarse only (a pallet, not yet a pose to fork from)
        for det in res.coarse:
            ok = [i for i, X in faces if np.hypot(det.X_LP.x - X.x, det.X_LP.y - X.y) < 0.10]
            if ok and ok[0] not in found:
                coarse.add(ok[0])
            elif not ok:
                counts["coarse with no pallet within 10 cm"] += 1
        counts["pallets found coarse only"] += len(coarse)
        for i in range(len(sc.pallets)):
            counts["pallets"] += 1
            by_class[sc.tags[0]] += 1
            if i in found or i in coarse:
                continue
            cause = _miss_cause(sc, i, res, spec)
            counts["missed"] += 1
            miss_causes[cause] += 1
        disturber.update(_disturber_statuses(sc, res, faces))
    rows = [[k, v] for k, v in counts.items()]
    table(f"Detection with the laser alone, {spec.name}, {n} random scenarios "
          f"({dict(by_class)})", ["", "count"], rows,
          "a pallet found by two of its faces counts once in 'pallets found', twice in 'correct "
          "detections'; false positive: an accepted detection > 10 cm or 2 deg from every face "
          "of every true "
          "pallet; split into those with no pallet within 30 cm and pose outliers of a real one")
    table("Causes of the misses", ["cause", "count"], [[k, v] for k, v in
                                                       miss_causes.most_common()])
    if outliers:
        table("Accepted detections of true pallets with a pose error over the limits",
              ["distance error mm", "yaw error deg", "reported sd x mm", "reported sd yaw deg"],
              [list(o) for o in outliers])
    table("Candidates on disturber clusters with PCP >= 80%", ["status", "count"],
          [[k, v] for k, v in disturber.items()] or [["(none)", 0]],
          "goal: none accepted")
    return {"counts": dict(counts), "miss_causes": dict(miss_causes),
            "disturber": dict(disturber), "pose_outliers": outliers}


def _speed_row(spec, finder, n_pal: int, n: int, seed: int, as_built: bool) -> tuple:
    """CPU time per scan (process time, ms) of ``finder`` on ``n`` scenes of ``n_pal`` pallets
    2.5-4 m ahead (drawings, or as-built 1200 x 800 pallets) before a wall."""
    rng = np.random.default_rng(seed)
    times, stages = [], []
    for _ in range(n):
        d = rng.uniform(2.5, 4.0)
        poses = [Pose2(d, (j - (n_pal - 1) / 2) * 1.1, np.radians(rng.uniform(-12, 12)))
                 for j in range(n_pal)]
        pals = [as_built_pallet(rng, "block-1200x800-800", X) if as_built
                else PalletInstance("epal-800", X) for X in poses]
        sc = Scene("speed", pals, [box("wall", d + 2.5, 0, 0, 0.2, 12, 2)])
        r, _ = sc.scan(spec, rng)
        scan = LaserScan.from_spec(spec, r)
        t = time.process_time()
        res = finder.find(scan)
        times.append(1e3 * (time.process_time() - t))
        stages.append(res.timing_ms)
    st = {k: float(np.median([s[k] for s in stages])) for k in stages[0]}
    return times, st


def speed(quick: bool, seed: int) -> dict:
    """Time per scan: the drawing (epal-800 in a world of drawings) and the family
    (block-1200x800-800, design estimation included, in a world of as-built pallets)."""
    out, rows = {}, []
    goals = {1: 3.0, 3: 8.0}  # ms, S300, family included (issue #11)
    for sensor in ("s300", "nanoscan3"):
        spec = load_scanner(sensor)
        for label, names, built in (("drawing epal-800", ["epal-800"], False),
                                    ("family block-1200x800", ["block-1200x800-800"], True)):
            finder = PalletFinder(names, spec)
            for n_pal in (1, 3):
                times, st = _speed_row(spec, finder, n_pal, 30 if quick else 150, seed, built)
                med = float(np.median(times))
                verdict = ("PASS" if med <= goals[n_pal] else "FAIL") if (
                    sensor == "s300" and built) else ""
                rows.append([spec.name, label, n_pal, med, pct(times, 99), st["hough"],
                             st["template"], st["fit"], st["pcp"], verdict])
                out[f"{sensor}-{label.split()[0]}-{n_pal}"] = {
                    "median_ms": med, "p99_ms": pct(times, 99), "stages_ms": st}
    table("CPU time per scan (ms), one process", ["sensor", "finder", "pallets", "median", "p99",
                                                   "hough", "template", "fit", "pcp", "goal"],
          rows, "stage columns: medians of wall time; goal (issue #11): S300 with the family, "
                "median <= 3 ms with one pallet and <= 8 ms with three")
    return out


def speed_peers(quick: bool, seed: int) -> dict:
    """The hand-written fast paths beside their library peers, same scenes (S300, the
    1200 x 800 family in an as-built world, one pallet), interleaved scene by scene: the
    compiled kernels (numba: casts, compass search, design search, polish; ``rlpf.kernels``,
    ``rlpf.design_kernels``) against their numpy references, the compass search against
    scipy's Nelder-Mead, the joint Gauss-Newton polish against scipy's least_squares. Ratio =
    median time / median time of the default (a candidate that passes costs its restarts too,
    so read the times with the detections)."""
    spec = load_scanner("s300")
    variants = {"default (compiled kernels, compass)": (FinderConfig(), True),
                "numpy (kernels off: casts, searches, polish)": (FinderConfig(), False),
                "scipy Nelder-Mead search": (FinderConfig(fit_direct_search="nelder-mead"),
                                             True),
                "scipy least_squares polish": (FinderConfig(fit_polish="least-squares"), True)}
    finders = {k: PalletFinder(["block-1200x800-800"], spec, cfg)
               for k, (cfg, _) in variants.items()}
    times: dict[str, list[float]] = {k: [] for k in variants}
    found: Counter = Counter()
    for j in range(10 if quick else 60):
        rng = np.random.default_rng([seed, j, 5])
        d = rng.uniform(2.0, 4.0)
        X = Pose2(d, rng.uniform(-0.3, 0.3), np.radians(rng.uniform(-12, 12)))
        sc = Scene("peers", [as_built_pallet(rng, "block-1200x800-800", X)],
                   [box("wall", d + 2.5, 0, 0, 0.2, 12, 2)])
        scan = LaserScan.from_spec(spec, sc.scan(spec, rng)[0])
        for k, (_, compiled) in variants.items():
            with contextlib.nullcontext() if compiled else kernels.disabled():
                t = time.process_time()
                res = finders[k].find(scan)
                times[k].append(1e3 * (time.process_time() - t))
            found[k] += any(np.hypot(q.X_LP.x - X.x, q.X_LP.y - X.y) < 0.03
                            for q in res.detections)
    ref = float(np.median(times[next(iter(variants))]))
    rows = [[k, float(np.median(v)), pct(v, 99), float(np.median(v)) / ref, found[k]]
            for k, v in times.items()]
    table("Fast paths beside their peers (S300, as-built 1200 x 800, one pallet)",
          ["finder", "median ms", "p99 ms", "ratio", "found"], rows,
          "same scans, interleaved; the default is the fastest at equal detections")
    return {r[0]: {"median_ms": r[1], "p99_ms": r[2], "ratio": r[3], "found": r[4]}
            for r in rows}


def main(quick: bool = False, seed: int = 0, out: str | None = None) -> int:
    res = {}
    for sensor in ("s300", "nanoscan3", "lms511"):
        res[f"table1-{sensor}"] = table1(sensor, quick, seed)
    res["crlb-nanoscan3"] = cramer_rao("nanoscan3", 100 if quick else 500, seed)
    res["crlb-s300"] = cramer_rao("s300", 100 if quick else 500, seed)
    res["detection-s300"] = detection("s300", 60 if quick else 300, seed)
    res["detection-nanoscan3"] = detection("nanoscan3", 60 if quick else 300, seed)
    for sensor in AS_BUILT_SENSORS:
        n = 40 if quick else 300
        res[f"as-built-tuning-{sensor}"] = as_built_detection(sensor, n, TUNING_SEEDS.start,
                                                              "seeds looked at while tuning")
        res[f"as-built-held-out-{sensor}"] = as_built_detection(sensor, n, HELD_OUT_SEED0,
                                                                "held out")
    res["speed"] = speed(quick, seed)
    res["speed-peers"] = speed_peers(quick, seed)
    write_json(out, res)
    return 0


# the data-sheet scanners, and the profile of the real-scan log of issue #11 (0.25 deg, 1 cm)
AS_BUILT_SENSORS = ("s300", "nanoscan3", "warehouse-log-0.25deg")
AS_BUILT_FINDER = ("block-1200x800-800", "block-1200x800-1200", "block-1200x1000-1000",
                   "block-1200x1000-1200")
TUNING_SEEDS = range(0, 1000)  # as-built seeds looked at while tuning; the held-out set
HELD_OUT_SEED0 = 1_000_000  # starts here and was not looked at


def _nearest_face(det, faces) -> tuple[float, float]:
    """Distance (m) and |yaw error| (rad) of a detection to the nearest true face."""
    return min((float(np.hypot(det.X_LP.x - F.x, det.X_LP.y - F.y)),
                abs(float(wrap_angle(det.X_LP.yaw - F.yaw)))) for F in faces)


def _on_pallet_shaped_cluster(sc: Scene, det) -> bool:
    """Is a detection on a block-like cluster with boxes at the middle and rear block
    positions too (9 boxes): the same 2D section as a pallet, the camera's case?"""
    p_W = sc.X_WL @ det.X_LP.translation()
    for o in sc.obstacles:
        if o.kind == "disturber" and len(o.solids) >= 9:
            cen = np.mean([q.X_WS.translation() for q in o.solids], axis=0)
            if np.hypot(*(cen - p_W)) < 1.0:
                return True
    return False


COARSE_PHANTOMS = "  of which phantoms (no pallet within 30 cm)"
TALLY_ROWS = (  # the as-built table's rows in this order, zeros shown
    "free pallets, unoccluded within 4 m", "found (free, eligible)",
    "found coarse only (free, eligible)",
    "scan plane above or below the blocks at the pallet (not counted)",
    "phantoms (accepted, no pallet within 30 cm)",
    "  of which on 9-box clusters at block positions (2D-identical)",
    "accepted with pose error > 3 cm / 1 deg",
    "coarse (pallet reported, pose too uncertain to fork)", COARSE_PHANTOMS,
    "blocked scenes", "blocked pallet reported blocked", "blocked pallet reported dockable")


@dataclass
class _Tally:
    """Counts of one finder setting over the as-built scenes (see ``as_built_detection``)."""

    c: Counter = field(default_factory=Counter)
    miss: Counter = field(default_factory=Counter)
    errs: list = field(default_factory=list)  # (mm, deg) of the accepted true pallets

    def score(self, sc: Scene, res, eligible: bool, plank: bool) -> None:
        """Count one scene's result; ``eligible`` and ``plank`` from :func:`_eligible`."""
        c, faces, X = self.c, face_poses(sc, 0), sc.X_LP(0)
        if plank:
            c["scan plane above or below the blocks at the pallet (not counted)"] += 1
        for det in res.detections:
            d, a = _nearest_face(det, faces)
            if d >= 0.3:
                c["phantoms (accepted, no pallet within 30 cm)"] += 1
                if _on_pallet_shaped_cluster(sc, det):
                    c["  of which on 9-box clusters at block positions (2D-identical)"] += 1
            elif d > 0.03 or a > np.radians(1.0):
                c["accepted with pose error > 3 cm / 1 deg"] += 1
        for det in res.coarse:  # reported apart: a pallet, not a pose to fork from
            c["coarse (pallet reported, pose too uncertain to fork)"] += 1
            if _nearest_face(det, faces)[0] >= 0.3:
                c[COARSE_PHANTOMS] += 1
        hit = [dt for dt in res.detections + res.blocked + res.coarse
               if np.hypot(dt.X_LP.x - X.x, dt.X_LP.y - X.y) < 0.10]
        if "blocked" in sc.tags:
            c["blocked scenes"] += 1
            if any(dt.status != "blocked" for dt in hit):
                c["blocked pallet reported dockable"] += 1
            elif hit:
                c["blocked pallet reported blocked"] += 1
            return
        c["free pallets, unoccluded within 4 m"] += eligible
        if hit and hit[0].status == "accepted":
            c["found (free, eligible)"] += eligible
            d, a = _nearest_face(hit[0], faces)
            self.errs.append((1e3 * d, np.degrees(a)))
        elif hit and hit[0].status == "coarse":
            c["found coarse only (free, eligible)"] += eligible
        elif eligible:
            near = [q for q in res.candidates if q.X_LP is not None and np.hypot(
                q.X_LP.x - X.x, q.X_LP.y - X.y) < 0.15]
            self.miss[near[0].status + ": " + near[0].reason.split("(")[0].split(":")[0][:50]
                      if near else "no candidate"] += 1

    def report(self, title: str, times: list[float]) -> dict:
        c, e = self.c, np.array(self.errs).reshape(-1, 2)
        n_el = max(c["free pallets, unoccluded within 4 m"], 1)
        rate = c["found (free, eligible)"] / n_el
        rate_any = (c["found (free, eligible)"] + c["found coarse only (free, eligible)"]) / n_el
        rows = [[k, c[k]] for k in TALLY_ROWS] + [[k, v] for k, v in c.items()
                                                   if k not in TALLY_ROWS]
        rows.append(["detection rate, accepted (goal >= 99 %)", f"{100 * rate:.1f} %"])
        rows.append(["detection rate, accepted or coarse", f"{100 * rate_any:.1f} %"])
        if len(e):
            rows += [["position error median / p95 / max mm",
                      f"{np.median(e[:, 0]):.1f} / {pct(e[:, 0], 95):.1f} / {e[:, 0].max():.1f}"],
                     ["yaw error median / p95 / max deg",
                      f"{np.median(e[:, 1]):.2f} / {pct(e[:, 1], 95):.2f} / {e[:, 1].max():.2f}"]]
        rows.append(["time per scan median / p99 ms",
                     f"{np.median(times):.1f} / {pct(times, 99):.1f}"])
        ok = (rate >= 0.99 and c["phantoms (accepted, no pallet within 30 cm)"] == 0
              and c[COARSE_PHANTOMS] == 0
              and c["accepted with pose error > 3 cm / 1 deg"] == 0
              and c["blocked pallet reported dockable"] == 0)
        table(title, ["", "value"], rows,
              "goals: >= 99 % found, 0 phantoms, 0 poses beyond 3 cm / 1 deg, 0 blocked "
              f"reported dockable: {'PASS' if ok else 'FAIL'}")
        table("Misses of eligible free pallets", ["cause", "count"],
              [[k, v] for k, v in self.miss.most_common()] or [["(none)", 0]])
        return {"counts": dict(c), "misses": dict(self.miss), "rate": rate,
                "rate_with_coarse": rate_any, "pass": bool(ok), "errors_mm_deg": e.tolist(),
                "time_ms_median": float(np.median(times))}


def _eligible(sc: Scene, spec) -> tuple[bool, bool]:
    """(eligible, plank): an unoccluded pallet within 4 m whose blocks the scan plane cuts;
    a free pallet in view that the plane passes above the blocks or in the bottom boards
    shows a plank (counted apart, not eligible)."""
    X = sc.X_LP(0)
    in_view = np.hypot(X.x, X.y) <= 4.0 and visibility(sc, 0, spec) >= 0.8
    on_blocks = block_height_fraction(sc, 0, spec) >= 0.5
    return in_view and on_blocks, in_view and not on_blocks and "blocked" not in sc.tags


def as_built_detection(sensor: str, n: int, seed0: int, label: str,
                       camera: bool = True) -> dict:
    """The as-built class (``sim.as_built``): pallets drawn from the families, a tilted scan
    plane, clutter, disturbers, people, blocked faces; the finder looks for the families (its
    designs are never the world's pallet). Counts per scene: the pallet found (within 10 cm of
    its entry face), found coarse (a pallet, too uncertain to fork), found as blocked, missed
    (unoccluded, within 4 m, the scan plane on its blocks), phantoms (accepted with no true face
    within 30 cm), accepted with a pose error beyond 3 cm / 1 deg. With ``camera``, the scenes
    where the laser leaves a candidate ambiguous are judged again with the camera's image (the
    paper's Algorithm 1: the consensus decides), and both settings are reported."""
    spec = load_scanner(sensor)
    finder = PalletFinder(list(AS_BUILT_FINDER), spec)
    renderer = cam = None
    if camera:
        from models.camera import load_camera
        from sim.camera import CameraRenderer
        cam = load_camera("default-640x480")
        renderer = CameraRenderer(cam, shadows=False)
    laser, look = _Tally(), _Tally()
    times, n_images = [], 0
    for k in range(n):
        sc = random_scenario(seed0 + k, classes=["as-built"], lighting=["normal"])
        scan = LaserScan.from_spec(spec, sc.scan(spec, np.random.default_rng([seed0 + k, 11]))[0])
        t = time.perf_counter()
        res = finder.find(scan)
        times.append(1e3 * (time.perf_counter() - t))
        view = _eligible(sc, spec)  # once per scene: it casts the scene twice more
        laser.score(sc, res, *view)
        if renderer is not None:
            if any(q.status == AMBIGUOUS for q in res.candidates):
                res = finder.find(scan, renderer.render(sc), cam)
                n_images += 1
            look.score(sc, res, *view)
    title = (f"As-built pallets ({label}, seeds {seed0}..{seed0 + n - 1}), {spec.name}, finder "
             f"looks for {', '.join(AS_BUILT_FINDER)}")
    out = laser.report(title + ", laser alone", times)
    if renderer is not None:
        out["with_camera"] = look.report(
            title + f", laser and camera (images of the {n_images} scenes with an ambiguous "
            "candidate)", times)
        out["with_camera"]["images"] = n_images
    return out
