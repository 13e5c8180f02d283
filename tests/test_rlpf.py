"""RLPF laser perception: each stage against known answers, and the finder as a whole."""

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from models.errors import InvalidScanError, UnknownModelError
from models.frames import Pose2
from models.pallet import load_pallet
from models.scanner import RangeNoise, load_scanner
from rlpf.config import ConfigError, FinderConfig
from rlpf.finder import ACCEPTED, AMBIGUOUS, PalletFinder
from rlpf.fit import refine
from rlpf.geometry import model_segments_P
from rlpf.laserscan import LaserScan
from rlpf.orientations import find_face_lines
from rlpf.pcp import percentage_of_coupled_points
from rlpf.pixelize import pixelize
from rlpf.template import make_template, match_on_line
from sim.cli import main
from sim.scenarios import disturber_cluster
from sim.world import Obstacle, PalletInstance, Scene, box

Z = 0.06
NANO = load_scanner("nanoscan3")
EPAL = load_pallet("epal-800")
SEGS = model_segments_P(EPAL, Z)


def scan_of(scene: Scene, spec=NANO, seed=0, noise=True) -> LaserScan:
    r, _ = scene.scan(spec, np.random.default_rng(seed), noise=noise)
    return LaserScan.from_spec(spec, r)


def one_pallet(X: Pose2, extra=()) -> Scene:
    return Scene("t", [PalletInstance("epal-800", X)],
                 [box("wall", X.x + 3.0, 0.0, 0.0, 0.2, 12.0, 2.0), *extra])


def test_pixelize_marks_pixels_with_points():
    pts = np.array([[1.005, 0.005], [1.009, 0.001], [2.0, -1.0], [9.0, 0.0]])
    grid, inside = pixelize(pts, 0.01, (0.0, 3.0), (-2.0, 2.0))
    assert inside.tolist() == [True, True, True, False]
    assert (grid.image > 0).sum() == 2
    cr = grid.to_pixel(pts[:1])
    assert grid.image[int(round(cr[0, 1])), int(round(cr[0, 0]))] == 255
    np.testing.assert_allclose(grid.to_metric(grid.to_pixel(pts)), pts, atol=1e-12)


@pytest.mark.parametrize("yaw_deg", [0.0, 7.5, -12.0])
def test_hough_finds_the_front_face_angle(yaw_deg):
    X = Pose2(3.0, 0.3, np.radians(yaw_deg))
    pts, _ = scan_of(one_pallet(X)).points()
    cfg = FinderConfig()
    grid, inside = pixelize(pts, cfg.resolution, cfg.roi_x, cfg.roi_y)
    lines = find_face_lines(grid, pts[inside], cfg.hough_theta_step_deg, cfg.hough_min_votes,
                            24, cfg.line_tolerance, cfg.segment_gap, cfg.min_segments)
    face = [ln for ln in lines if abs(ln.c - X.translation() @ ln.normal) < 0.03]
    assert face, "no Hough line on the front face"
    err = np.degrees(np.angle(np.exp(1j * (face[0].normal_angle - X.yaw))))
    assert abs(err) <= cfg.hough_theta_step_deg + 0.25  # one accumulator bin
    assert len(face[0].segments) >= 3  # the three front blocks


def test_rotated_template_peaks_at_the_true_position():
    X = Pose2(3.2, -0.4, np.radians(10.0))
    pts, _ = scan_of(one_pallet(X), noise=False).points()
    cfg = FinderConfig()
    grid, inside = pixelize(pts, cfg.resolution, cfg.roi_x, cfg.roi_y)
    lines = find_face_lines(grid, pts[inside], 0.5, 5, 24, 0.04, 0.06, 2)
    line = min(lines, key=lambda ln: abs(ln.c - X.translation() @ ln.normal))
    tpl = make_template(EPAL, Z, line.normal_angle, cfg.resolution, 0.04)
    matches = match_on_line(grid, line, tpl, 0.0, 3, 0.4, NANO.angle_increment)
    best = max(matches, key=lambda m: m.score)
    assert np.hypot(best.X_LP.x - X.x, best.X_LP.y - X.y) <= 1.5 * cfg.resolution
    assert best.score > 0.8
    # shifted by one block pitch the score drops
    assert all(m.score < best.score for m in matches if m is not best)


@pytest.mark.parametrize("dx,dy,dyaw", [(0.3, 0.0, 10), (0.0, 0.3, -10), (-0.2, -0.2, 10),
                                        (0.2, 0.2, -10)])
def test_fit_converges_from_rough_initial_pose(dx, dy, dyaw):
    X = Pose2(3.0, 0.2, np.radians(6.0))
    scan = scan_of(one_pallet(X), seed=3)
    init = Pose2(X.x + dx, X.y + dy, X.yaw + np.radians(dyaw))
    fit = refine(SEGS, np.asarray(scan.ranges), scan.angles(), init, 0.008,
                 coarse_scales=(0.3, 0.1), final_scale=0.024, max_evals=400)
    assert np.hypot(fit.X_LP.x - X.x, fit.X_LP.y - X.y) < 0.01
    assert abs(np.degrees(fit.X_LP.yaw - X.yaw)) < 0.5
    sd = np.sqrt(np.diag(fit.covariance))
    assert 1e-4 < sd[0] < 0.01 and 1e-5 < sd[2] < np.radians(1)


def test_pcp_full_for_true_pose_and_falls_when_blocks_are_occluded():
    X = Pose2(3.0, 0.0, np.radians(8.0))
    pts, _ = scan_of(one_pallet(X)).points()
    pr = percentage_of_coupled_points(SEGS, X, NANO.angles(), cKDTree(pts), 0.024)
    assert pr.pcp >= 0.97 and pr.n_simulated > 20
    # a box in front of the left front block occludes it
    p = X @ np.array([-0.4, 0.35])
    occluded = one_pallet(X, [box("box", float(p[0]), float(p[1]), X.yaw, 0.2, 0.2, 0.5)])
    pts2, _ = scan_of(occluded).points()
    pr2 = percentage_of_coupled_points(SEGS, X, NANO.angles(), cKDTree(pts2), 0.024)
    assert pr2.pcp < 0.9 and pr2.n_coupled < pr.n_coupled - 8
    # and a pose 5 cm off couples fewer points
    off = Pose2(X.x + 0.05, X.y, X.yaw)
    assert percentage_of_coupled_points(SEGS, off, NANO.angles(), cKDTree(pts), 0.024).pcp < 0.5


@pytest.mark.parametrize("sensor", ["nanoscan3", "s300"])
def test_finder_accepts_a_pallet_seen_at_an_angle(sensor):
    spec = load_scanner(sensor)
    X = Pose2(3.0, -0.2, np.radians(12.0))
    res = PalletFinder(["epal-800"], spec).find(scan_of(one_pallet(X), spec, seed=1))
    assert len(res.detections) == 1
    d = res.detections[0]
    assert d.status == ACCEPTED and d.pcp >= 0.9
    assert np.hypot(d.X_LP.x - X.x, d.X_LP.y - X.y) < 0.02
    assert abs(np.degrees(d.X_LP.yaw - X.yaw)) < 1.0
    assert d.covariance.shape == (3, 3) and np.all(np.linalg.eigvalsh(d.covariance) > 0)
    assert set(res.timing_ms) >= {"pixelize", "hough", "template", "fit", "pcp", "total"}


def test_two_pallets_side_by_side_are_both_found_and_selected():
    Xa, Xb = Pose2(3.0, -0.55, np.radians(10)), Pose2(3.6, 0.5, np.radians(10))
    sc = Scene("two", [PalletInstance("epal-800", Xa), PalletInstance("epal-800", Xb)],
               [box("wall", 7.0, 0, 0, 0.2, 12, 2)])
    scan = scan_of(sc, seed=2)
    res = PalletFinder(["epal-800"], NANO, select="nearest").find(scan)
    assert len(res.detections) == 2
    assert res.selected.X_LP.x == pytest.approx(Xa.x, abs=0.02)
    far = PalletFinder(["epal-800"], NANO, select=lambda d: -d.distance).find(scan)
    assert far.selected.X_LP.x == pytest.approx(Xb.x, abs=0.02)


def test_no_pallet_no_detection():
    sc = Scene("empty", [], [box("wall", 5.0, 0, 0, 0.2, 12, 2), box("box", 3.0, 1.0, 0.3, 0.6,
                                                                      0.4, 0.5)])
    res = PalletFinder(["epal-800", "epal-1200"], NANO).find(scan_of(sc))
    assert res.detections == []


def test_block_like_disturber_is_never_accepted_by_the_laser():
    # boxes laid out exactly like the front blocks: the middle blocks a pallet shows through
    # its openings are missing, so the PCP falls below acceptance
    rng = np.random.default_rng(0)
    d = disturber_cluster(Pose2(3.0, 0.0, 0.0), rng, jitter=0.0, depth_factor=(1.0, 1.0))
    sc = Scene("dist", [], [d, box("wall", 6.0, 0, 0, 0.2, 12, 2)])
    res = PalletFinder(["epal-800"], NANO).find(scan_of(sc))
    assert res.detections == []
    near = [c for c in res.candidates if c.X_LP is not None and abs(c.X_LP.x - 3.0) < 0.05]
    assert near and all(c.status != ACCEPTED and c.pcp < 0.9 for c in near)
    # the same cluster far off-axis (no middle block visible through the openings)
    X_off = Pose2(3.0, 1.5, np.arctan2(1.5, 3.0))  # face turned to the laser
    d_off = disturber_cluster(X_off, rng, jitter=0.0, depth_factor=(1.0, 1.0))
    res_off = PalletFinder(["epal-800"], NANO).find(scan_of(Scene("d", [], [d_off])))
    assert res_off.detections == []
    assert all(c.status in (AMBIGUOUS, "rejected") for c in res_off.candidates)
    # deeper boxes seen at an angle show their sides inside the pockets: rejected
    d2 = disturber_cluster(Pose2(3.0, 0.0, np.radians(14)), rng, jitter=0.0,
                           depth_factor=(2.5, 2.5))
    res2 = PalletFinder(["epal-800"], NANO).find(scan_of(Scene("d2", [], [d2])))
    assert res2.detections == []


def test_scan_with_only_invalid_beams_gives_no_detection():
    scan = LaserScan(NANO.angle_min, NANO.angle_increment, NANO.range_min, NANO.range_max,
                     np.full(NANO.num_beams, np.nan))
    res = PalletFinder(["epal-800"], NANO).find(scan)
    assert res.detections == [] and res.beam_counts["nan"] == NANO.num_beams


def test_bad_inputs_give_typed_errors():
    with pytest.raises(InvalidScanError):
        LaserScan(0.0, 0.01, 0.1, 10.0, np.array([1.0, -1.0]))
    with pytest.raises(InvalidScanError):
        LaserScan.from_spec(NANO, np.ones(10))
    with pytest.raises(UnknownModelError):
        PalletFinder(["no-such-pallet"], NANO)
    with pytest.raises(ConfigError):
        PalletFinder([], NANO)
    with pytest.raises(ConfigError):
        PalletFinder(["epal-800"], NANO, select="random")
    with pytest.raises(ConfigError):
        FinderConfig(pcp_accept=0.7, pcp_ambiguous=0.8)
    with pytest.raises(ConfigError):
        PalletFinder(["epal-800"], NANO, FinderConfig(laser_height=0.5))  # above the blocks


def test_cli_detect(tmp_path, capsys):
    X = Pose2(2.5, 0.1, np.radians(9.0))
    scan = scan_of(one_pallet(X), load_scanner("s300"), seed=4)
    f = tmp_path / "scan.json"
    f.write_text(json.dumps(scan.to_dict()))
    png = tmp_path / "debug.png"
    assert main(["detect", str(f), "--pallet", "epal-800", "--pallet", "epal-1200",
                 "--png", str(png)]) == 0
    first = capsys.readouterr().out.strip().splitlines()[0]
    out = json.loads(first)
    assert set(out) >= {"detections", "candidates"} and "timing_ms" not in out
    assert main(["detect", str(f), "--pallet", "epal-800", "--pallet", "epal-1200"]) == 0
    assert capsys.readouterr().out.strip().splitlines()[0] == first  # same bytes again
    assert main(["detect", str(f), "--pallet", "epal-800", "--timing"]) == 0
    assert "timing_ms" in json.loads(capsys.readouterr().out.strip().splitlines()[0])
    det = out["detections"][0]
    assert set(det) >= {"pallet", "x", "y", "yaw", "pcp", "status", "reason", "covariance"}
    assert det["pallet"] == "epal-800" and abs(det["x"] - X.x) < 0.03
    assert png.stat().st_size > 20000
    jl = tmp_path / "scans.jsonl"
    jl.write_text("\n".join(json.dumps(scan.to_dict()) for _ in range(3)))
    assert main(["detect", str(jl)]) == 0
    assert len(capsys.readouterr().out.strip().splitlines()) == 3
    bad = tmp_path / "bad.json"
    bad.write_text('{"ranges": [1, 2]}')
    assert main(["detect", str(bad)]) == 2
    assert "missing field" in capsys.readouterr().err
    assert main(["detect", str(f), "--pallet", "crate"]) == 2


def test_noise_free_scan_is_fit_exactly():
    X = Pose2(2.5, 0.3, np.radians(-9.0))
    spec = NANO.with_noise(RangeNoise.off())
    res = PalletFinder(["epal-800"], spec).find(scan_of(one_pallet(X), spec, noise=False))
    d = res.detections[0]
    assert np.hypot(d.X_LP.x - X.x, d.X_LP.y - X.y) < 1e-4
    assert abs(d.X_LP.yaw - X.yaw) < 1e-4
    _ = Obstacle  # the world's obstacle type is part of the scene API used above


def test_culled_pallet_caster_agrees_with_the_shared_ray_caster():
    from models.raycast import cast_rays
    from rlpf.geometry import predicted_ranges, segments_in_L

    rng = np.random.default_rng(5)
    for _ in range(20):
        X = Pose2(rng.uniform(1.5, 5), rng.uniform(-2, 2), rng.uniform(-np.pi, np.pi))
        ang = np.linspace(-np.pi, np.pi, 721)
        r0, h0 = cast_rays(np.zeros(2), ang, segments_in_L(SEGS, X))
        r1, h1 = predicted_ranges(SEGS, X, ang)
        np.testing.assert_array_equal(np.isfinite(r0), np.isfinite(r1))
        np.testing.assert_allclose(r0[np.isfinite(r0)], r1[np.isfinite(r1)], rtol=1e-12)
        np.testing.assert_array_equal(h0, h1)


def test_line_cache_gives_the_same_lines_without_a_new_transform(monkeypatch):
    """The finder's passes share a per-scan cache of clusters' lines: a cluster of the very
    same points gives the very same lines, and is not Hough-transformed again."""
    import rlpf.orientations as ori
    from rlpf.orientations import find_face_lines_local

    spec = load_scanner("s300")
    sc = Scene("cache", [PalletInstance("epal-800", Pose2(2.5, 0.2, 0.1))],
               [box("wall", 5.0, 0, 0, 0.2, 8, 2)])
    r, _ = sc.scan(spec, np.random.default_rng(3))
    pts, _ = LaserScan.from_spec(spec, r).points()
    cfg = FinderConfig()
    calls = []
    real = ori.find_face_lines
    monkeypatch.setattr(ori, "find_face_lines", lambda *a, **k: calls.append(1) or real(*a, **k))
    args = (pts, cfg, spec.noise.range_sigma, spec.angle_increment, 0.5, 0.3)
    plain = find_face_lines_local(*args)
    n_plain, cache = len(calls), {}
    first = find_face_lines_local(*args, cache=cache)
    again = find_face_lines_local(*args, cache=cache)
    assert len(calls) == 2 * n_plain > 0  # the cached call transformed nothing
    for x, y in ((plain, first), (first, again)):
        assert [(ln.normal_angle, ln.c, ln.votes, ln.segments) for ln in x] == [
            (ln.normal_angle, ln.c, ln.votes, ln.segments) for ln in y]
        assert all(np.array_equal(u.point_indices, v.point_indices)
                   for u, v in zip(x, y, strict=True))
    assert any(abs(ln.c - 2.5) < 0.2 for ln in plain)


def test_points_on_a_long_side_between_the_rows_are_conflicts():
    """A point on the line of a pallet's long side, between its rows of blocks (where the
    side of a deeper box would be, seen at a slant), contradicts the pallet; one beyond the
    side, or on a block's side, does not."""
    from rlpf.geometry import model_segments_P
    from rlpf.pcp import free_space_conflicts

    m = load_pallet("epal-800")
    segs = model_segments_P(m, 0.06)
    X = Pose2(2.0, -0.5, 0.2)
    h, d = m.width / 2, 0.036
    pts_P = np.array([[0.30, -h + 0.005], [0.30, h - 0.01], [0.30, -h - 2.5 * d],
                      [0.07, -h + 0.003]])
    band = (0.05, 0.07, 0.0)  # level scan plane at block height: no board is reached
    conflict, boards = free_space_conflicts(segs, X, X @ pts_P, m, band, d)
    assert conflict.tolist() == [True, True, False, False] and not boards.any()
