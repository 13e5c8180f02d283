"""Coarse pallets (confirmed, pose too uncertain to fork), the beam footprint in the PCP, the
restarts of a drawing's fit, and the ground truth of the scan plane's height at a pallet."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from models.frames import Pose2, wrap_angle
from models.pallet import load_pallet
from models.scanner import load_scanner
from rlpf.config import FinderConfig
from rlpf.finder import COARSE, PalletFinder
from rlpf.geometry import model_segments_P
from rlpf.laserscan import LaserScan
from rlpf.pcp import percentage_of_coupled_points
from sim.ground_truth import block_height_fraction
from sim.scenarios import build_scenario
from sim.world import PalletInstance, Scene, box

S300 = load_scanner("s300")


def _scan(sc: Scene, spec=S300, seed=0) -> LaserScan:
    return LaserScan.from_spec(spec, sc.scan(spec, np.random.default_rng(seed))[0])


def test_far_pallet_on_s300_is_coarse_not_a_detection():
    """Head-on at 3 m the S300's 0.5 deg beams give a yaw sd of ~0.7 deg: the pallet is
    reported (coarse, near its true pose), never as a detection to fork from; the same scan
    with looser accuracy limits gives the same pose as a detection."""
    sc = build_scenario("single-pallet", 3)
    scan = _scan(sc)
    res = PalletFinder(["epal-800"], S300).find(scan)
    assert not res.detections and len(res.coarse) == 1
    d, X = res.coarse[0], sc.X_LP(0)
    assert d.status == COARSE and "too uncertain to fork" in d.reason
    assert np.degrees(np.sqrt(d.covariance[2, 2])) > FinderConfig().max_sd_yaw_deg
    assert np.hypot(d.X_LP.x - X.x, d.X_LP.y - X.y) < 0.03
    assert abs(np.degrees(wrap_angle(d.X_LP.yaw - X.yaw))) < 2.0
    loose = PalletFinder(["epal-800"], S300, FinderConfig(max_sd_yaw_deg=3.0, max_sd_xy=0.05))
    res2 = loose.find(scan)
    assert len(res2.detections) == 1 and not res2.coarse
    assert np.allclose(res2.detections[0].X_LP.to_array(), d.X_LP.to_array())
    assert res.to_dict()["coarse"][0]["status"] == "coarse"


def test_pcp_ignores_beams_whose_footprint_straddles_an_edge():
    """With the S300's beam footprint, beams that straddle a block edge (possible mixed pixels)
    leave the simulated set: fewer simulated points, the PCP of the true pose not lower, and
    the depth evidence (coupled points behind the entry face) unchanged."""
    epal = load_pallet("epal-800")
    segs = model_segments_P(epal, 0.06)
    X = Pose2(3.0, 0.1, np.radians(8.0))
    sc = Scene("one", [PalletInstance("epal-800", X)], [box("wall", 6.0, 0, 0, 0.2, 10, 2)])
    sc.laser_height = 0.06
    pts, _ = _scan(sc, seed=4).points()
    tree = cKDTree(pts)
    core = percentage_of_coupled_points(segs, X, S300.angles(), tree, 0.036)
    wide = percentage_of_coupled_points(segs, X, S300.angles(), tree, 0.036,
                                        footprint=S300.beam_divergence)
    assert wide.n_simulated < core.n_simulated
    assert wide.pcp >= core.pcp
    assert wide.n_depth == core.n_depth >= 2


def test_drawing_fit_restarts_leave_a_local_optimum():
    """An EPAL 800 at 2.4 m, 5 deg off, on the S300 (a scene of the kind the independent
    simulator of issue #11 makes): the pose-only fit from the template stopped 27 mm and
    1.4 deg off with a 0.18 deg sd; the restarts (shifted and turned starts) find the better
    optimum, within 1 cm and 0.5 deg."""
    rng = np.random.default_rng([24, 77])
    d, b, yaw = rng.uniform(2, 4), rng.uniform(-0.35, 0.35), np.radians(rng.uniform(-15, 15))
    X = Pose2(d * np.cos(b), d * np.sin(b), float(b + yaw))
    obs = [box("wall", d + 2.0 + rng.uniform(0, 2), 0, 0, 0.2, 14, 3),
           box("wall", d / 2, 3 + rng.uniform(0, 1), 0, 10, 0.2, 3)]
    for _ in range(3):
        px, py = rng.uniform(1, 6), rng.uniform(-3, 3)
        if np.hypot(px - X.x, py - X.y) > 1.2:
            obs.append(box("post", px, py, 0, 0.12, 0.12, 3))
    sc = Scene("indep", [PalletInstance("epal-800", X)], obs)
    sc.laser_height = 0.06
    scan = LaserScan.from_spec(S300, sc.scan(S300, rng)[0])
    res = PalletFinder(["epal-800"], S300).find(scan)
    assert len(res.detections) == 1
    q = res.detections[0].X_LP
    assert np.hypot(q.x - X.x, q.y - X.y) < 0.01
    assert abs(np.degrees(wrap_angle(q.yaw - X.yaw))) < 0.5


def test_block_height_fraction_sees_a_scan_plane_above_the_blocks():
    """EPAL blocks span 22-100 mm: a level plane at 60 mm hits them, one at 110 mm (the deck
    boards) does not, and a plane that climbs 0.6 deg from 70 mm is above them at 3 m."""
    X = Pose2(3.0, 0.0, 0.0)
    sc = Scene("one", [PalletInstance("epal-800", X)], [])
    sc.laser_height = 0.06
    assert block_height_fraction(sc, 0, S300) == 1.0
    sc.laser_height = 0.11
    assert block_height_fraction(sc, 0, S300) == 0.0
    sc.laser_height, sc.laser_pitch = 0.07, -np.radians(0.6)
    assert block_height_fraction(sc, 0, S300) < 0.5


def test_as_built_bench_accounts_for_every_eligible_pallet(capsys):
    """The as-built bench on a few scenes, laser alone and with the camera: every eligible free
    pallet is found, found coarse, or a counted miss; the camera pass never finds fewer."""
    from sim.bench.perception import as_built_detection

    out = as_built_detection("nanoscan3", 6, 0, "test")
    for r in (out, out["with_camera"]):
        c = r["counts"]
        n = c.get("free pallets, unoccluded within 4 m", 0)
        got = c.get("found (free, eligible)", 0) + c.get("found coarse only (free, eligible)", 0)
        assert n > 0 and got + sum(r["misses"].values()) == n
    assert out["with_camera"]["rate_with_coarse"] >= out["rate_with_coarse"]
    assert "laser and camera" in capsys.readouterr().out


def test_camera_confirming_a_pose_in_doubt_gives_a_coarse_pallet():
    """As-built scene 273 (a 1200 x 800 pallet at 3.1 m, the log profile): the fit runs 33 mm
    along the face, the face overruns the model's end and the candidate is ambiguous; the
    camera confirms a pallet 4 px from the laser pose (inside its 6 px gate, about 3.5 cm
    there). A pallet is there, but not at a pose to fork from: coarse, not a detection."""
    from models.camera import load_camera
    from sim.bench.perception import AS_BUILT_FINDER
    from sim.camera import CameraRenderer
    from sim.scenarios import random_scenario

    spec = load_scanner("warehouse-log-0.25deg")
    sc = random_scenario(273, classes=["as-built"], lighting=["normal"])
    scan = LaserScan.from_spec(spec, sc.scan(spec, np.random.default_rng([273, 11]))[0])
    finder = PalletFinder(list(AS_BUILT_FINDER), spec)
    X = sc.X_LP(0)
    near = [c for c in finder.find(scan).candidates if c.X_LP is not None
            and np.hypot(c.X_LP.x - X.x, c.X_LP.y - X.y) < 0.1 and c.status == "ambiguous"]
    assert near and near[0].pose_doubt
    cam = load_camera("default-640x480")
    res = finder.find(scan, CameraRenderer(cam, shadows=False).render(sc), cam)
    assert not [d for d in res.detections if np.hypot(d.X_LP.x - X.x, d.X_LP.y - X.y) < 0.1]
    got = [d for d in res.coarse if np.hypot(d.X_LP.x - X.x, d.X_LP.y - X.y) < 0.1]
    assert got and "camera confirms" in got[0].reason and "in doubt" in got[0].reason
