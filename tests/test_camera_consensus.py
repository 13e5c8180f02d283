"""Camera consensus (the paper's Sections 4-5) on known cases: the chamfer score is minimal at
the true template position, occluded laser points are filtered, every bad image is rejected
with its reason, a real pallet is confirmed and a block-like disturber cluster is not."""

import cv2
import numpy as np
import pytest

from models.camera import load_camera
from models.frames import Pose2
from models.pallet import load_pallet
from models.scanner import load_scanner
from rlpf import camera_consensus as cc
from rlpf.config import FinderConfig
from rlpf.finder import ACCEPTED, AMBIGUOUS, REJECTED, Candidate, PalletFinder
from rlpf.laserscan import LaserScan
from sim.camera import CameraRenderer
from sim.scenarios import build_scenario, disturber_cluster
from sim.world import PalletInstance, Scene, box

H = 0.06  # m, laser height
CAM = load_camera("default-640x480")
MODEL = load_pallet("epal-800")
X_LP = Pose2(3.2, 0.15, np.radians(6.0))  # the pallet (or the cluster) in L = W


@pytest.fixture(scope="module")
def renderer():
    return CameraRenderer(CAM, shadows=False)


def wall():
    return box("wall", 6.5, 0.0, 0.0, 0.2, 14.0, 2.5, color=(0.8, 0.8, 0.76))


@pytest.fixture(scope="module")
def pallet_case(renderer):
    """A pallet at X_LP: (scene, image, scan points in L)."""
    sc = Scene("p", [PalletInstance("epal-800", X_LP)], [wall()], seed=3)
    spec = load_scanner("s300")
    r, _ = sc.scan(spec, np.random.default_rng(0))
    return sc, renderer.render(sc), LaserScan.from_spec(spec, r)


@pytest.fixture(scope="module")
def disturber_case(renderer):
    """Boxes laid out exactly like the front blocks of an EPAL at X_LP (the paper's Fig. 6)."""
    rng = np.random.default_rng(5)
    sc = Scene("d", [], [disturber_cluster(X_LP, rng, jitter=0.0, depth_factor=(1.0, 1.0)),
                         wall()], seed=4)
    spec = load_scanner("s300")
    r, _ = sc.scan(spec, np.random.default_rng(1))
    return sc, renderer.render(sc), LaserScan.from_spec(spec, r)


def ambiguous(pose: Pose2) -> Candidate:
    return Candidate("epal-800", pose, 1.0, 0.0, X_LP=pose, pcp=0.85, status=AMBIGUOUS,
                     reason="PCP 85% in [80, 90)%: needs the camera consensus")


def judge(scan: LaserScan, image, camera=CAM, pose: Pose2 = X_LP) -> Candidate:
    """An ambiguous candidate at ``pose`` through PalletFinder._consensus (Algorithm 1)."""
    finder = PalletFinder(["epal-800"], "s300")
    ctx = finder._context(scan, image, camera)  # the scan points the consensus projects
    c = ambiguous(pose)
    finder._consensus(c, ctx)
    return c


# --------------------------------------------------------------------- chamfer -------------
def test_chamfer_score_is_minimal_at_the_true_template_position():
    polys = cc.pallet_face_polygons(CAM, MODEL, X_LP, H)
    allp = np.concatenate([uv for _, uv in polys])
    u0, v0 = (np.floor(allp.min(axis=0)) - 30).astype(int)
    w, h = (np.ceil(allp.max(axis=0) - allp.min(axis=0)) + 60).astype(int)
    tpl = cc.template_from_labels(cc.rasterize_labels(polys, (u0, v0, w, h)))
    # the "image" edges: the same outline moved by (du, dv) = (4, -3) px
    edges = np.zeros(tpl.shape, np.uint8)
    vv, uu = np.nonzero(tpl)
    edges[vv - 3, uu + 4] = 255
    cfg = cc.ConsensusConfig()
    dt = cc.chamfer_dt(edges, cfg)
    r = 12
    box_ = (r + 2, r + 2, w - 2 * r - 4, h - 2 * r - 4)
    smap = cc.chamfer_map(dt, tpl, box_, r)
    dv, du = np.unravel_index(int(np.argmin(smap)), smap.shape)
    assert (du - r, dv - r) == (4, -3)
    assert smap[dv, du] == pytest.approx(0.0, abs=1e-6)
    assert cc.chamfer_score(dt, tpl, 4, -3) == pytest.approx(0.0, abs=1e-6)
    # equation (1) grows smoothly away from the truth (at most 1 px per px of shift)
    d = [cc.chamfer_score(dt, tpl, 4 + k, -3 + k) for k in range(6)]
    assert all(0 < b - a <= np.sqrt(2) + 1e-6 for a, b in zip(d[:-1], d[1:], strict=True))
    assert cc.chamfer_score(dt, tpl, 0, 0) > 1.5


def test_rendered_pallet_matches_at_its_true_pose(pallet_case):
    sc, img, scan = pallet_case
    res = cc.consensus(img, CAM, MODEL, X_LP, H, scan.points()[0])
    assert res.accepted, res.reason
    assert res.distance_px <= 2.0  # the image match is where the laser puts the pallet
    assert res.d_chamfer < 1.5
    # a pose 0.25 m to the side is not confirmed
    off = cc.consensus(img, CAM, MODEL, Pose2(X_LP.x, X_LP.y + 0.25, X_LP.yaw), H)
    assert not off.accepted
    assert off.d_chamfer_laser > res.d_chamfer + 1.0


# --------------------------------------------------------------------- camera-LRF image ------
def test_occluded_laser_points_are_filtered():
    """A post in front of a wall, the camera 0.4 m to the left of the laser: the wall points
    that the laser sees but the camera cannot (behind the post from the camera) are hidden."""
    cam = CAM.with_X_LC(CAM.X_LC().__class__(CAM.X_LC().rotation(), [0.0, 0.4, 0.2]))
    sc = Scene("o", [], [box("post", 2.0, 0.0, 0.0, 0.2, 0.2, 2.0),
                         box("wall", 4.0, 0.0, 0.0, 0.2, 8.0, 2.0)])
    spec = load_scanner("s300")
    r, ids = sc.scan(spec, noise=False)
    scan = LaserScan.from_spec(spec, r)
    p, idx = scan.points()
    vis = cc.occlusion_filter(cam, p)
    # ground truth: the segment from the camera centre (in plan) to the point crosses the post
    c = np.array([0.0, 0.4])
    hidden = np.zeros(len(p), bool)
    for k, q in enumerate(p):
        t = np.linspace(0.0, 0.97, 400)[:, None]
        s = c + t * (q - c)
        hidden[k] = np.any((np.abs(s[:, 0] - 2.0) < 0.1) & (np.abs(s[:, 1]) < 0.1))
    on_wall = ids[idx] == 1
    assert hidden[on_wall].sum() >= 5
    caught = (~vis & hidden).sum() / hidden.sum()
    assert caught >= 0.8  # nearly every hidden wall point is filtered
    assert vis[~hidden].mean() > 0.97  # and the visible ones are kept
    pts = cc.camera_lrf_points(cam, p)
    assert not (pts.visible & ~pts.in_fov).any()
    assert pts.in_fov.sum() < len(p)  # the 270 deg scan is wider than the camera's view


# --------------------------------------------------------------------- safety ----------------
def test_missing_camera_keeps_the_laser_only_behaviour(pallet_case):
    _, _, scan = pallet_case
    c = judge(scan, None, camera=None)
    assert c.status == AMBIGUOUS and "no camera image given" in c.reason
    assert c.camera is None


@pytest.mark.parametrize("make, why", [
    (lambda img: None, "no camera image"),
    (lambda img: img[:400], "camera image is 640x400"),
    (lambda img: img.astype(np.float32), "dtype float32"),
    (lambda img: np.zeros_like(img), "black camera image"),
    (lambda img: np.full_like(img, 255), "saturated camera image"),
    (lambda img: img[:, :, 0:2], "shape"),
    (lambda img: [[1, 2], [3, 4]], "not an array"),
])
def test_bad_images_are_rejected_with_their_reason(pallet_case, make, why):
    _, img, scan = pallet_case
    c = judge(scan, make(img))
    assert c.status == REJECTED
    assert why in c.camera["reason"] and why in c.reason


def test_unreadable_image_file_is_rejected(pallet_case, tmp_path):
    _, img, scan = pallet_case
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n not really a png")
    c = judge(scan, str(bad))
    assert c.status == REJECTED and "not a readable image" in c.camera["reason"]
    c = judge(scan, str(tmp_path / "missing.png"))
    assert c.status == REJECTED and "cannot read image file" in c.camera["reason"]
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), img[:, :, ::-1])
    assert judge(scan, str(good)).status == ACCEPTED


def test_calibration_that_puts_the_pallet_outside_the_image_is_rejected(pallet_case):
    _, img, scan = pallet_case
    from pydrake.math import RigidTransform, RotationMatrix

    turned = CAM.with_X_LC(RigidTransform(RotationMatrix.MakeZRotation(np.radians(70.0)))
                           @ CAM.X_LC())
    c = judge(scan, img, camera=turned)
    assert c.status == REJECTED and "outside the camera image" in c.camera["reason"]
    no_cal = judge(scan, img, camera=None)
    assert no_cal.status == REJECTED and "no camera calibration" in no_cal.camera["reason"]


def test_a_saturated_pallet_region_is_rejected(pallet_case):
    _, img, scan = pallet_case
    burnt = img.copy()
    burnt[150:300, 150:500] = 255
    c = judge(scan, burnt)
    assert c.status == REJECTED and "saturated" in c.camera["reason"]


# --------------------------------------------------------------------- verdicts --------------
def test_ambiguous_real_pallet_in_normal_light_is_accepted(pallet_case):
    _, img, scan = pallet_case
    c = judge(scan, img)
    assert c.status == ACCEPTED, c.reason
    assert c.camera["verdict"] == ACCEPTED and c.camera["distance_px"] <= 6.0
    assert set(c.camera) >= {"d_chamfer_px", "distance_px", "laser_uv", "match_uv"}


def test_ambiguous_disturber_cluster_is_rejected(disturber_case):
    sc, img, scan = disturber_case
    c = judge(scan, img)
    assert c.status == REJECTED, c.reason
    assert "do not match" in c.camera["reason"] or "gate" in c.camera["reason"]


def test_finder_accepts_through_the_camera_and_reports_a_detection(renderer):
    """End to end: a pallet the laser cannot confirm alone (here: no amount of depth evidence
    suffices) is ambiguous; with the image it is confirmed, and the reason says the camera
    confirmed it."""
    sc = build_scenario("single-pallet", 3)
    spec = load_scanner("s300")
    r, _ = sc.scan(spec, np.random.default_rng(0))
    scan = LaserScan.from_spec(spec, r)
    finder = PalletFinder(["epal-800"], spec, FinderConfig(min_depth_points=10_000))
    laser = finder.find(scan)
    assert [c for c in laser.candidates if c.status == AMBIGUOUS]
    assert not laser.detections and not laser.coarse
    res = finder.find(scan, image=renderer.render(sc), camera=CAM)
    # confirmed: a detection, or (S300 at 3 m: yaw sd ~0.8 deg) a coarse pallet, not to fork
    confirmed = res.detections + res.coarse
    assert len(confirmed) == 1
    assert "camera confirms" in confirmed[0].reason
    if res.coarse:
        sd_yaw = np.degrees(np.sqrt(confirmed[0].covariance[2, 2]))
        assert confirmed[0].status == "coarse" and sd_yaw > finder.config.max_sd_yaw_deg
    judged = [c for c in res.candidates if c.camera is not None]
    assert judged and judged[0].camera["verdict"] == ACCEPTED


def test_detect_cli_with_image_and_camera(tmp_path, capsys, renderer):
    import json

    from sim.cli import main

    sc = build_scenario("single-pallet", 3)
    spec = load_scanner("s300")
    r, _ = sc.scan(spec, np.random.default_rng(0))
    scan = tmp_path / "scan.json"
    scan.write_text(json.dumps(LaserScan.from_spec(spec, r).to_dict()))
    img = tmp_path / "img.png"
    cv2.imwrite(str(img), renderer.render(sc)[:, :, ::-1])
    png = tmp_path / "debug.png"
    assert main(["detect", str(scan), "--image", str(img), "--camera", "default-640x480",
                 "--png", str(png)]) == 0
    out = json.loads(capsys.readouterr().out.splitlines()[0])
    judged = [c for c in out["candidates"] if "camera" in c]
    assert all(c["camera"]["verdict"] in (ACCEPTED, REJECTED) for c in judged)
    assert png.exists() and (tmp_path / "debug-camera.png").exists()
    # an image without its calibration is a usage error
    assert main(["detect", str(scan), "--image", str(img)]) == 2


def test_candidate_straddling_two_pallets_is_rejected(renderer):
    """Two pallets side by side: a laser candidate shifted by one block spacing (its blocks
    on the right pallet's centre and left blocks and on the left pallet's right block, its
    middle opening on the gap between the pallets) is not confirmed; the real ones are."""
    right, left = Pose2(3.5, -0.55, 0.0), Pose2(3.5, 0.55, 0.0)
    sc = Scene("two", [PalletInstance("epal-800", right), PalletInstance("epal-800", left)],
               [wall()], seed=7)
    img = renderer.render(sc)
    for X in (right, left):
        res = cc.consensus(img, CAM, MODEL, X, H)
        assert res.accepted and res.bridge_contrast < 0.25
    straddle = cc.consensus(img, CAM, MODEL, Pose2(3.5, -0.2, 0.0), H)
    assert not straddle.accepted, straddle.reason
    # even with a lax chamfer threshold: the middle "opening" has no boards above it
    lax = cc.ConsensusConfig(max_chamfer_px=3.0, yaw_offsets_deg=())
    straddle = cc.consensus(img, CAM, MODEL, Pose2(3.5, -0.2, 0.0), H, cfg=lax)
    assert not straddle.accepted and "does not look like" in straddle.reason


# --------------------------------------------------------------------- entry-face check ------
def test_face_parts_are_the_boards_of_the_entry_face():
    """The parts judged over each fork opening are the entry face's own boards: for the EPAL's
    800 face the cross board and the deck-board ends (not the gaps between deck boards); for
    its 1200 face the deck board above and the bottom board below (the pocket is open between
    them, up to the deck)."""
    blocks, bridges = cc.face_parts_P(MODEL, H)
    assert len(blocks) == 3 and len(bridges) == 2
    y0, y1 = MODEL.pockets(H)[0]
    cross = [r for r in bridges[0] if r[2:] == pytest.approx((0.100, 0.122))]
    assert len(cross) == 1 and cross[0][:2] == pytest.approx((y0, y1))
    deck = sorted(r for r in bridges[0] if r[2:] == pytest.approx((0.122, 0.144)))
    # deck boards 1 (-0.4..-0.255) and 2 (-0.2125..-0.1125) over the opening -0.3..-0.0725
    assert [r[:2] for r in deck] == [pytest.approx((-0.3, -0.255)),
                                     pytest.approx((-0.2125, -0.1125))]
    _, bridges_1200 = cc.face_parts_P(load_pallet("epal-1200"), H)
    assert all(sorted(r[2:] for r in br) == [pytest.approx((0.0, 0.022)),
                                              pytest.approx((0.122, 0.144))]
               for br in bridges_1200)


def _bench_case(sensor: str, k: int, renderer):
    """Scene k of the bench's false-positive-at-scale run (seed 0), its scan and image."""
    from sim.bench.campaign import _scale_scene

    sc = _scale_scene(k, 0)
    spec = load_scanner(sensor)
    r, _ = sc.scan(spec, np.random.default_rng([0, k, 2]))
    return sc, LaserScan.from_spec(spec, r), renderer.render(sc)


def _no_false_positive(sc, res) -> None:
    from sim.ground_truth import face_poses

    faces = [X for i in range(len(sc.pallets)) for X in face_poses(sc, i)]
    for d in res.detections:
        assert any(np.hypot(d.X_LP.x - X.x, d.X_LP.y - X.y) < 0.10 and abs(
            np.degrees(d.X_LP.yaw - X.yaw)) < 2.0 for X in faces), f"false positive {d}"


def test_block_like_cluster_of_unlike_boxes_is_not_confirmed(renderer):
    """nanoScan3, bench scene 798 (bright light): three tall boxes laid out like an EPAL's
    front blocks, one cardboard and two grey, no pallet. The laser finds a candidate at PCP
    81% (ambiguous) whose edges match the template (D 1.8 px, on the laser pose): the boxes
    are not one material, so the camera must not confirm it."""
    sc, scan, img = _bench_case("nanoscan3", 798, renderer)
    assert not sc.pallets
    finder = PalletFinder(["epal-800", "epal-1200", "gma-48x40-40"], "nanoscan3")
    res = finder.find(scan, image=img, camera=CAM)
    assert res.detections == []
    judged = [c for c in res.candidates if c.camera is not None]
    assert judged, "the laser candidate must reach the camera"
    for c in judged:
        assert c.status == REJECTED
        assert c.camera["d_chamfer_px"] <= 2.0  # the edges alone would have confirmed it
        assert "does not look like the front blocks" in c.camera["reason"]


def test_candidate_straddling_two_pallets_of_the_bench_is_not_confirmed(renderer):
    """S300, bench scene 668 (bright): two EPALs side by side 0.26 m apart; the laser's
    best candidate puts a block on each pallet's inner blocks and an opening on the gap
    (PCP 100%, made ambiguous by its rival, the real left pallet). Its edges match (D 1.4
    px) but the boards over that opening are the background: rejected; the real pallet it
    overlapped is then confirmed."""
    sc, scan, img = _bench_case("s300", 668, renderer)
    assert len(sc.pallets) == 2
    names = ["epal-800", "epal-1200", "gma-48x40-40"]
    left = sc.X_LP(1)
    # with the earlier accuracy gate (sd 0.75 deg) and with the default (1/3 deg: too uncertain
    # is a coarse pallet, no longer rejected before the camera) the straddler reaches the
    # camera; the real pallet is confirmed (accepted, or coarse with the default)
    for cfg, by_camera in ((FinderConfig(max_sd_yaw_deg=0.75, max_sd_xy=0.02), True),
                           (FinderConfig(), True)):
        res = PalletFinder(names, "s300", cfg).find(scan, image=img, camera=CAM)
        _no_false_positive(sc, res)
        straddle = [c for c in res.candidates if c.X_LP is not None
                    and np.hypot(c.X_LP.x - 3.82, c.X_LP.y + 0.12) < 0.05]
        assert straddle and straddle[0].status == REJECTED
        if by_camera:
            assert "the boards over fork opening" in straddle[0].camera["reason"]
        assert any(np.hypot(d.X_LP.x - left.x, d.X_LP.y - left.y) < 0.05
                   for d in res.detections + res.coarse)


def test_prepared_image_gives_the_same_verdict(pallet_case):
    """The per-image work shared by the candidates of one image changes nothing."""
    _, img, scan = pallet_case
    pts = scan.points()[0]
    direct = cc.consensus(img, CAM, MODEL, X_LP, H, pts)
    prep = cc.prepare_image(img, CAM, pts)
    for _ in range(2):
        shared = cc.consensus(prep, CAM, MODEL, X_LP, H)
        assert shared.to_dict() | {"time_ms": 0} == direct.to_dict() | {"time_ms": 0}
    bad = cc.prepare_image(np.zeros_like(img), CAM, pts)
    assert not cc.consensus(bad, CAM, MODEL, X_LP, H).accepted


def test_two_confirmed_overlapping_hypotheses_are_both_refused(renderer):
    """two-pallets seed 4, nanoScan3, the 1200 x 800 family: a candidate straddling the two
    pallets (one block spacing off the right one) and the left pallet, overlapping, are both
    confirmed by the camera. Keeping the one judged first accepted the straddler; now neither
    is trusted and nothing off a true pallet is reported."""
    from sim.scenarios import build_scenario

    spec = load_scanner("nanoscan3")
    sc = build_scenario("two-pallets", seed=4)
    r, _ = sc.scan(spec, np.random.default_rng(4))
    finder = PalletFinder(["block-1200x800-800", "block-1200x800-1200"], spec)
    res = finder.find(LaserScan.from_spec(spec, r), image=renderer.render(sc), camera=CAM)
    truth = [sc.X_LP(i) for i in range(len(sc.pallets))]
    for d in res.detections:
        assert min(np.hypot(d.X_LP.x - t.x, d.X_LP.y - t.y) for t in truth) < 0.05
    contradicted = [c for c in res.candidates if "neither is trusted" in c.reason]
    assert len(contradicted) >= 2 and all(c.status == REJECTED for c in contradicted)


def test_camera_confirms_all_refuses_a_pallet_shaped_box_cluster(renderer):
    """Nine boxes at exactly an EPAL's block positions and depths: the 2D section of a pallet,
    which the laser accepts. With ``camera_confirms_all`` the image (no boards, boxes of other
    heights) must confirm it too, and it is refused; without the option it stays accepted (the
    paper asks the camera only in the PCP 80-90 % band)."""
    X = Pose2(2.2, 0.1, np.radians(6.0))
    for seed in range(6):  # the first layout the laser accepts (jitter-free, exact depths)
        rng = np.random.default_rng(seed)
        sc = Scene("d", [], [disturber_cluster(X, rng, jitter=0.0, with_rear=True,
                                               depth_factor=(1.0, 1.0)), wall()], seed=4)
        spec = load_scanner("nanoscan3")
        scan = LaserScan.from_spec(spec, sc.scan(spec, np.random.default_rng(seed))[0])
        laser = PalletFinder(["epal-800"], spec).find(scan)
        if laser.detections:
            break
    assert laser.detections, "the laser alone should take the cluster for a pallet"
    img = renderer.render(sc)
    plain = PalletFinder(["epal-800"], spec).find(scan, image=img, camera=CAM)
    assert plain.detections
    strict = PalletFinder(["epal-800"], spec, FinderConfig(camera_confirms_all=True)).find(
        scan, image=img, camera=CAM)
    assert not strict.detections and not strict.coarse
    judged = [c for c in strict.candidates if c.camera is not None]
    assert judged and all(c.status == REJECTED for c in judged)
