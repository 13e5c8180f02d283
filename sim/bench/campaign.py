"""``rlpf-dock bench campaign``: the paper's experimental campaign (Section 7) with the camera.

1. The campaign: 150 scenarios like the paper's (pallets at ~2-4.5 m, -15..+15 deg, industrial
   and laboratory clutter, one or two pallets, block-like disturber clusters, fallen objects,
   lighting dim..saturating), the full RLPF (laser + camera consensus of the ambiguous
   candidates), printed beside the paper's 145 correct / 5 missed for light / 0 false positives,
   with the cause of every miss; and the camera on its own: its verdict on every fitted
   candidate of those scenes with PCP >= 80% (true pallets, pose outliers, no pallet),
   whatever the laser decided, per lighting.
2. False positives at scale: >= 1000 trials, a third of them a disturber cluster with no
   pallet and a third a cluster beside a pallet. Goal: no false positive; misses <= 1% outside
   the lighting extremes; misses under dim and saturating light reported separately.
3. Calibration: the LRF-camera extrinsics recovered from 10 simulated checkerboard captures
   (goal 5 mm, 0.2 deg).
4. Speed of the consensus step on 640x480 images (goal: median <= 10 ms).

Images are rendered with ``CameraRenderer(shadows=False)`` (textures on): about 2x faster, and
shadows change little for edge matching on these scenes; an image is rendered only for scans
with an ambiguous candidate (the consensus is asked only then), so the laser-only verdicts are
unchanged by the camera.

Scoring: a detection is correct when it is within 10 cm and 2 deg of an entry face of a true
pallet, else it is a false positive. A true pallet that fewer than 80% of its own beams reach
(occluded by clutter) and that is not found is a *preventive miss* (the paper's Sec. 7: the
truck must not dock there anyway), not counted as a miss.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from models.frames import Pose2, wrap_angle
from models.scanner import load_scanner
from rlpf.camera_consensus import consensus
from rlpf.finder import ACCEPTED, AMBIGUOUS, PalletFinder
from rlpf.laserscan import LaserScan
from sim.bench.common import pct, table, write_json
from sim.ground_truth import face_poses, visibility
from sim.scenarios import build_scenario, random_scenario
from sim.world import LIGHTING, Scene

PALLETS = ("epal-800", "epal-1200", "gma-48x40-40")
EXTREME = ("dim", "saturating")
PAPER = {"scenarios": 150, "correct": 145, "missed (light)": 5, "false positives": 0}


def _near(X: Pose2, Y: Pose2, d: float = 0.10, a_deg: float = 2.0) -> bool:
    return bool(np.hypot(X.x - Y.x, X.y - Y.y) < d
                and abs(float(wrap_angle(X.yaw - Y.yaw))) < np.radians(a_deg))


# --------------------------------------------------------------------- one trial -------------
@dataclass
class Trial:
    seed: int
    cls: str
    lighting: str
    n_pallets: int
    found: int = 0
    preventive: int = 0
    misses: list[str] = field(default_factory=list)  # cause of each missed pallet
    false_positives: list[str] = field(default_factory=list)
    consensus: list[dict] = field(default_factory=list)  # every candidate the camera judged
    stress: list[dict] = field(default_factory=list)  # the camera on every fitted candidate
    rendered: bool = False

    @property
    def correct(self) -> bool:
        return not self.misses and not self.false_positives


class Runner:
    """Runs scenes through the laser, renders the image when a candidate is ambiguous, runs
    the full RLPF and scores the result against the ground truth."""

    def __init__(self, sensor: str = "s300", camera: str = "default-640x480") -> None:
        from sim.camera import CameraRenderer

        self.spec = load_scanner(sensor)
        self.finder = PalletFinder(list(PALLETS), self.spec)
        self.renderer = CameraRenderer(camera, shadows=False)
        self.camera = self.renderer.spec
        self.render_ms: list[float] = []

    def run(self, scene: Scene, rng_seed, judge_all: bool = False) -> Trial:
        """One scene; ``judge_all``: also ask the camera about every fitted candidate with a
        PCP >= 80% (whatever the laser decided), to measure the consensus on its own."""
        t = Trial(scene.seed, scene.tags[0] if scene.tags else scene.name, scene.lighting,
                  len(scene.pallets))
        r, _ = scene.scan(self.spec, np.random.default_rng(rng_seed))
        scan = LaserScan.from_spec(self.spec, r)
        res = self.finder.find(scan)
        img = None
        if judge_all or any(c.status == AMBIGUOUS for c in res.candidates):
            t0 = time.perf_counter()
            img = self.renderer.render(scene)
            self.render_ms.append(1e3 * (time.perf_counter() - t0))
        if any(c.status == AMBIGUOUS for c in res.candidates):
            res = self.finder.find(scan, image=img, camera=self.camera)
            t.rendered = True
        faces = [(i, X) for i in range(len(scene.pallets)) for X in face_poses(scene, i)]
        if judge_all:
            pts, _ = scan.points()
            for c in res.candidates:
                if c.X_LP is None or (c.pcp or 0.0) < self.finder.config.pcp_ambiguous:
                    continue
                cr = consensus(img, self.camera, self.finder._model(c.pallet), c.X_LP,
                               self.finder.config.laser_height, pts,
                               self.finder.config.consensus)
                t.stress.append({"kind": self._kind(c.X_LP, faces), "seed": scene.seed,
                                 "lighting": scene.lighting,
                                 "cls": t.cls, "laser": c.status, **cr.to_dict()})
        found = set()
        for det in res.detections:
            ok = [i for i, X in faces if _near(det.X_LP, X)]
            if ok:
                found.add(ok[0])
                continue
            via = "camera" if "camera:" in det.reason else "laser"
            near = [X for _, X in faces if _near(det.X_LP, X, 0.3, 10.0)]
            if near:
                dxy = 1e3 * np.hypot(det.X_LP.x - near[0].x, det.X_LP.y - near[0].y)
                dyaw = np.degrees(abs(float(wrap_angle(det.X_LP.yaw - near[0].yaw))))
                what = f"pose outlier: {dxy:.0f} mm, {dyaw:.1f} deg"
            else:
                what = "no pallet there"
            t.false_positives.append(f"{det.pallet} at ({det.X_LP.x:.2f}, {det.X_LP.y:.2f}) "
                                     f"PCP {100 * det.pcp:.0f}% via {via}: {what}")
        for c in res.candidates:
            if c.camera is None or c.X_LP is None:
                continue
            kind = self._kind(c.X_LP, faces)
            t.consensus.append({"true": kind == "pallet", "kind": kind, "lighting": scene.lighting,
                                "cls": t.cls, "pallet": c.pallet, "status": c.status,
                                **c.camera})
        for i in range(len(scene.pallets)):
            if i in found:
                t.found += 1
                continue
            X = scene.X_LP(i)
            vis = visibility(scene, i, self.spec)
            if vis < 0.8:
                t.preventive += 1
                continue
            t.misses.append(self._cause(res, X, scene.lighting))
        return t

    @staticmethod
    def _kind(X_LP: Pose2, faces) -> str:
        if any(_near(X_LP, X) for _, X in faces):
            return "pallet"
        return "pose outlier" if any(_near(X_LP, X, 0.3, 10.0) for _, X in faces) else (
            "no pallet")

    @staticmethod
    def _cause(res, X: Pose2, lighting: str) -> str:
        near = [c for c in res.candidates if c.X_LP is not None
                and np.hypot(c.X_LP.x - X.x, c.X_LP.y - X.y) < 0.15]
        near.sort(key=lambda c: -(c.pcp or 0.0))
        cam = [c for c in near if c.camera is not None]
        if cam:
            why = cam[0].camera["reason"]
            for key, short in (("D_chamfer", "edges do not match the template"),
                               ("from the laser pose", "image match outside the gate"),
                               ("yaw doubtful", "image disagrees with the laser's yaw"),
                               ("saturated", "pallet region saturated"),
                               ("hidden", "pallet hidden behind a nearer object"),
                               ("contrast", "too dark"), ("outside", "outside the image")):
                if key in why:
                    why = short
                    break
            return f"camera ({lighting}): {why[:50]}"
        if near:
            reason = near[0].reason.split(";")[0].split(" (")[0].split(": sd")[0]
            return f"laser: {reason[:60]}"
        view = abs(float(wrap_angle(X.yaw - np.arctan2(X.y, X.x))))
        if view > np.radians(40):
            return "laser: face too oblique"
        return "laser: no candidate from Hough/template"


# --------------------------------------------------------------------- the benches -----------
def campaign(runner: Runner, n: int, seed: int) -> dict:
    """The paper's campaign: n random scenarios of every class and lighting."""
    trials = []
    for k in range(n):
        sc = random_scenario(seed * 7_000_003 + k)
        trials.append(runner.run(sc, [seed, k, 1], judge_all=True))
    n_correct = sum(t.correct for t in trials)
    n_fp = sum(len(t.false_positives) for t in trials)
    light_miss = sum(1 for t in trials if t.misses and not t.false_positives and all(
        t.lighting in EXTREME and m.startswith("camera") for m in t.misses))
    other_miss = sum(1 for t in trials if t.misses and not t.false_positives) - light_miss
    prev = sum(t.preventive > 0 and t.correct for t in trials)
    table(f"The paper's campaign: {n} scenarios, laser ({runner.spec.name}) + camera consensus",
          ["", "this work", "paper"],
          [["scenarios", n, PAPER["scenarios"]],
           ["correct", n_correct, PAPER["correct"]],
           ["  of which with a preventive miss (pallet occluded)", prev, "-"],
           ["missed, lighting extremes (camera)", light_miss, PAPER["missed (light)"]],
           ["missed, other causes", other_miss, 0],
           ["scenarios with a false positive", sum(bool(t.false_positives) for t in trials),
            PAPER["false positives"]],
           ["camera asked (scenes with an ambiguous candidate)",
            sum(t.rendered for t in trials), "-"]],
          "correct: every visible pallet found, nothing else accepted")
    causes = Counter(m for t in trials for m in t.misses)
    rows = [[t.seed, t.cls, t.lighting, m] for t in trials for m in t.misses]
    rows += [[t.seed, t.cls, t.lighting, "FALSE POSITIVE " + f] for t in trials
             for f in t.false_positives]
    table("Every miss of the campaign and its cause", ["seed", "class", "lighting", "cause"],
          rows or [["-", "-", "-", "(none)"]])
    by = Counter((t.cls, t.lighting) for t in trials)
    table("Campaign mix (scenarios per class and lighting)", ["class", *LIGHTING],
          [[c, *[by[(c, lt)] for lt in LIGHTING]] for c in sorted({t.cls for t in trials})])
    stress = [c for t in trials for c in t.stress]
    consensus_table(stress, "The camera on its own: every fitted candidate of the campaign with "
                    "PCP >= 80%, whatever the laser decided")
    return {"n": n, "correct": n_correct, "stress": stress, "missed_light": light_miss,
            "missed_other": other_miss,
            "false_positives": n_fp, "causes": dict(causes), "trials": [
                {"seed": t.seed, "class": t.cls, "lighting": t.lighting,
                 "pallets": t.n_pallets, "found": t.found, "preventive": t.preventive,
                 "misses": t.misses, "false_positives": t.false_positives} for t in trials]}


def _scale_scene(k: int, seed: int) -> Scene:
    s = seed * 9_000_011 + k
    if k % 3 == 0:
        sc = build_scenario("disturber-only", s)
    elif k % 3 == 1:
        sc = build_scenario("disturber-cluster", s)
    else:
        sc = random_scenario(s)
    sc.lighting = LIGHTING[(k // 3) % len(LIGHTING)]
    return sc


def false_positives_at_scale(runner: Runner, n: int, seed: int) -> dict:
    trials = []
    t0 = time.perf_counter()
    for k in range(n):
        sc = _scale_scene(k, seed)
        trials.append(runner.run(sc, [seed, k, 2]))
    wall = time.perf_counter() - t0
    rows = []
    out = {}
    for group, lights in (("normal + bright", ("normal", "bright")), ("dim", ("dim",)),
                          ("saturating", ("saturating",)), ("all", LIGHTING)):
        ts = [t for t in trials if t.lighting in lights]
        pallets = sum(t.n_pallets - t.preventive for t in ts)
        miss = [m for t in ts for m in t.misses]
        miss_cam = [m for m in miss if m.startswith("camera")]
        fp = sum(len(t.false_positives) for t in ts)
        rows.append([group, len(ts), pallets, sum(t.found for t in ts), len(miss),
                     100 * len(miss) / max(pallets, 1), len(miss_cam),
                     100 * len(miss_cam) / max(pallets, 1), fp])
        out[group] = {"trials": len(ts), "pallets": pallets, "missed": len(miss),
                      "missed_camera": len(miss_cam), "false_positives": fp}
    table(f"False positives at scale, {runner.spec.name}: {n} trials ({n // 3} disturber "
          "clusters without a pallet, "
          f"{n // 3} beside one, the rest random), {wall:.0f} s",
          ["lighting", "trials", "pallets", "found", "missed", "miss %", "by camera",
           "camera %", "false pos."], rows,
          "pallets: visible pallets (>= 80% of their beams reach them); goal 0 false positives "
          "and <= 1% missed outside dim/saturating")
    causes = Counter(m for t in trials for m in t.misses)
    table("Causes of the misses (all lighting)", ["cause", "count"],
          [[k, v] for k, v in causes.most_common()] or [["(none)", 0]])
    fps = [[t.seed, t.cls, t.lighting, f] for t in trials for f in t.false_positives]
    if fps:
        table("False positives", ["seed", "class", "lighting", "detection"], fps)
    cons = [c for t in trials for c in t.consensus]
    consensus_table(cons)
    out["causes"] = dict(causes)
    out["false_positive_list"] = fps
    out["consensus"] = cons
    return out


def consensus_table(cons: list[dict], title: str = "Camera consensus verdicts on the "
                    "candidates it judged") -> None:
    rows = []
    for kind in ("pallet", "pose outlier", "no pallet"):
        for lt in LIGHTING:
            cs = [c for c in cons if c["kind"] == kind and c["lighting"] == lt]
            if not cs:
                continue
            d = [c["d_chamfer_px"] for c in cs if c["d_chamfer_px"] is not None]
            rows.append([kind, lt, len(cs), sum(c["verdict"] == ACCEPTED for c in cs),
                         float(np.median(d)) if d else float("nan"),
                         pct(d, 95) if kind == "pallet" else pct(d, 5)])
    table(title, ["candidate", "lighting", "judged", "accepted", "median D px",
                  "p95 / p5 D px"], rows,
          "pallet: within 10 cm and 2 deg of a true face; pose outlier: a true pallet within "
          "0.3 m and 10 deg but fitted worse; D: best oriented chamfer score (eq. 1) in the "
          "window; p95 for pallets, p5 for the others")


def calibration_bench(quick: bool, seed: int) -> dict:
    from pydrake.math import RigidTransform, RollPitchYaw

    from models.camera import load_camera
    from rlpf.calibration import calibrate_captures
    from sim.calibration_captures import DEFAULT_BOARD, make_captures

    cam = load_camera("default-640x480")
    rows, out = [], []
    for k in range(1 if quick else 5):
        rng = np.random.default_rng([seed, k, 3])
        # the camera was bumped: the truth differs from the file's nominal mounting
        X_true = cam.X_LC() @ RigidTransform(RollPitchYaw(np.radians(rng.uniform(-2, 2, 3))),
                                             rng.uniform(-0.02, 0.02, 3))
        t0 = time.perf_counter()
        caps = make_captures(10, seed * 100 + k, cam, "s300", X_true)
        t1 = time.perf_counter()
        pts = [c.points()[0] for c in caps]
        res = calibrate_captures([c.image for c in caps], pts, cam, DEFAULT_BOARD, cam.X_LC())
        t2 = time.perf_counter()
        dt, dr = res.errors_to(X_true)
        e0 = res.errors_to(cam.X_LC())
        rows.append([k, len(res.observations), sum(c.retakes for c in caps[-1:]),
                     1e3 * e0[0], np.degrees(e0[1]), 1e3 * dt, np.degrees(dr),
                     1e3 * float(np.linalg.norm(res.sd_translation_m)),
                     np.degrees(float(np.linalg.norm(res.sd_rotation_rad))), 1e3 * res.rms_m,
                     t1 - t0, 1e3 * (t2 - t1)])
        out.append({"translation_error_m": dt, "rotation_error_deg": float(np.degrees(dr)),
                    "used": len(res.observations), "rejected": res.rejected})
    table("LRF-camera calibration from 10 simulated captures (S300, 60 scans per board pose, "
          "9x12 board of 50 mm squares at 0.7-1.6 m)",
          ["run", "used", "retakes", "bump mm", "bump deg", "err mm", "err deg", "1-sd mm",
           "1-sd deg", "rms mm", "sim s", "solve ms"], rows,
          "bump: truth vs the camera file's nominal mounting (the initial guess); goal err <= 5 "
          "mm and <= 0.2 deg")
    return {"runs": out}


def speed(runner: Runner, n: int, seed: int) -> dict:
    """Time of the consensus step (one candidate, 640x480 image): CPU time of this process
    with OpenCV on one thread (robust to other processes on the machine), and wall time."""
    import os

    import cv2

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    cpu, wall, n_done, k = [], [], 0, 0
    while n_done < n and k < 20 * n:
        sc = random_scenario(seed * 5_000_011 + k, classes=["single", "two", "industrial",
                                                            "laboratory"], lighting=["normal"])
        k += 1
        r, _ = sc.scan(runner.spec, np.random.default_rng(k))
        scan = LaserScan.from_spec(runner.spec, r)
        res = runner.finder.find(scan)
        cands = [c for c in res.candidates if c.X_LP is not None and c.status != "rejected"]
        if not cands:
            continue
        img = runner.renderer.render(sc)
        pts, _ = scan.points()
        c = cands[0]
        m = runner.finder._model(c.pallet)
        h = runner.finder.config.laser_height
        consensus(img, runner.camera, m, c.X_LP, h, pts)  # warm caches
        t0, c0 = time.perf_counter(), time.process_time()
        consensus(img, runner.camera, m, c.X_LP, h, pts)
        cpu.append(1e3 * (time.process_time() - c0))
        wall.append(1e3 * (time.perf_counter() - t0))
        n_done += 1
    cv2.setNumThreads(threads)
    load = os.getloadavg()[0]
    table(f"Speed of the camera consensus (640x480, one candidate, OpenCV on 1 thread; load "
          f"average {load:.1f} on {os.cpu_count()} cores during the run)",
          ["runs", "CPU median ms", "CPU p90 ms", "CPU p99 ms", "wall median ms", "wall p99 ms",
           "render ms (sim only)"],
          [[len(cpu), float(np.median(cpu)), pct(cpu, 90), pct(cpu, 99), float(np.median(wall)),
            pct(wall, 99),
            float(np.median(runner.render_ms)) if runner.render_ms else float("nan")]],
          "goal: median <= 10 ms. The whole step for one candidate, the per-image work (image "
          "checks, camera-LRF points) included. CPU time is this process's; wall time grows "
          "with the load")
    return {"cpu_median_ms": float(np.median(cpu)), "cpu_p90_ms": pct(cpu, 90),
            "cpu_p99_ms": pct(cpu, 99), "wall_median_ms": float(np.median(wall)),
            "wall_p99_ms": pct(wall, 99), "load_average": load}


def main(quick: bool = False, seed: int = 0, out: str | None = None) -> int:
    t0 = time.perf_counter()
    runner = Runner()
    res = {"calibration": calibration_bench(quick, seed)}
    res["campaign"] = campaign(runner, 40 if quick else 150, seed)
    res["scale"] = false_positives_at_scale(runner, 150 if quick else 1050, seed)
    # the S300 (0.5 deg) is the paper's scanner class; its laser stage dominates the misses.
    # The same campaign with a denser scanner shows what the camera consensus does then.
    dense = Runner("nanoscan3")
    res["campaign-nanoscan3"] = campaign(dense, 40 if quick else 150, seed)
    res["scale-nanoscan3"] = false_positives_at_scale(dense, 150 if quick else 1050, seed)
    res["speed"] = speed(runner, 20 if quick else 100, seed)
    print(f"\ncampaign bench: {time.perf_counter() - t0:.0f} s")
    write_json(out, res)
    return 0
