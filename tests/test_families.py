"""Pallet families, the world as built, and the finder's real-scene stages (issue #11)."""

from __future__ import annotations

import numpy as np
import pytest

from models.errors import ModelError
from models.frames import Pose2
from models.pallet import load_pallet
from models.pallet_family import (
    PARAMS,
    family_from_dict,
    family_names,
    find_family_face,
    load_family,
)
from models.scanner import load_scanner
from rlpf.config import FinderConfig
from rlpf.finder import ACCEPTED, BLOCKED, Candidate, PalletFinder
from rlpf.geometry import model_segments_P
from rlpf.laserscan import LaserScan
from rlpf.orientations import find_face_lines_local
from sim.as_built import as_built_pallet
from sim.world import FLOOR, PalletInstance, Scene, box


def _sorted_rows(a: np.ndarray) -> np.ndarray:
    return a[np.lexsort(a.T[::-1])]


# ------------------------------------------------------------------ families -----------------
@pytest.mark.parametrize("name", family_names())
def test_family_ranges_are_ordered_and_sourced(name):
    fam = load_family(name)
    assert fam.source and fam.description
    assert set(fam.ranges) == set(PARAMS)
    for k, r in fam.ranges.items():
        assert r.lo <= r.nominal <= r.hi, k
    # every design in the bank is a valid pallet from each face (blocks inside the footprint)
    for face in fam.face_names:
        f = fam.face(face)
        for d in f.extremes():
            m = f.design(d)
            assert len(m.front_sections(0.06)) == 3
            assert m.length == pytest.approx(fam.ranges["length" if f.family.faces[
                fam.face_names.index(face)] == "length" else "width"].nominal, abs=1e-9)


def test_epal1_nominal_is_the_epal_drawing_and_block_family_contains_it():
    for face in ("800", "1200"):
        drawing = load_pallet(f"epal-{face}").sections(0.06)
        nominal = find_family_face(f"epal1-{face}").nominal.sections(0.06)
        assert np.allclose(_sorted_rows(drawing), _sorted_rows(nominal), atol=1e-9)
    r = load_family("block-1200x800").ranges
    assert r["row_depth_outer"].lo < 0.145 <= r["row_depth_outer"].hi
    assert r["column_width_outer"].lo < 0.100 < r["column_width_outer"].hi
    assert r["column_width_centre"].lo < 0.145 <= r["column_width_centre"].hi


def test_fast_sections_equal_the_models():
    rng = np.random.default_rng(3)
    for name in ("block-1200x800-800", "block-1200x800-1200", "block-1200x1000-1000"):
        f = find_family_face(name)
        for _ in range(5):
            p = {k: float(rng.uniform(r.lo, r.hi)) for k, r in f.family.ranges.items()}
            fast = f.block_sections_P(p, 0.06)
            slow = f.design(p).sections(0.06)
            assert np.allclose(_sorted_rows(fast), _sorted_rows(slow), atol=1e-12)


def test_bad_family_files_are_errors():
    good = {"name": "x", "source": "s", "faces": {"800": "length"},
            "design": {k: r.nominal if hasattr(r, "nominal") else r for k, r in
                       load_family("block-1200x800").ranges.items()}}
    good["design"] = {k: [v.lo, v.nominal, v.hi] for k, v in
                      load_family("block-1200x800").ranges.items()}
    family_from_dict(good)
    for bad, rule in (({"row_depth_outer": [0.15, 0.1, 0.2]}, "lo <= nominal"),
                      ({"column_width_outer": [-0.1, 0.1, 0.2]}, "> 0"),
                      ({"block_height": "tall"}, "number")):
        d = {**good, "design": {**good["design"], **bad}}
        with pytest.raises(ModelError, match=rule):
            family_from_dict(d)
    with pytest.raises(ModelError, match="unknown"):
        family_from_dict({**good, "design": {**good["design"], "spin": 1.0}})
    with pytest.raises(ModelError):
        find_family_face("block-1200x800").design({"row_depth_outer": 0.5})


def test_as_built_pallets_vary_within_the_family_and_are_reproducible():
    f = find_family_face("block-1200x800-800")
    rng = np.random.default_rng(7)
    draws = [f.sample(rng) for _ in range(30)]
    r = f.family.ranges
    tol = 4 * f.family.block_tolerance
    for m, rec in draws:
        secs = m.sections(0.06)  # the front row: blocks within 3 cm of the face plane (as
        front = secs[secs[:, 0] < 0.03]  # built, each side is a few mm off on its own)
        assert len(front) >= 3  # the entry face's blocks are never missing
        for k in ("row_depth_outer", "column_width_outer"):
            assert r[k].lo <= rec["params"][k] <= r[k].hi
        w = front[:, 1] - front[:, 0]  # block depths of the front row
        assert np.all(w > r["row_depth_outer"].lo - tol - 0.03)
    assert any(rec["damage"] for _, rec in draws)
    # never the finder's object: no two draws alike, none equal to the nominal design
    nominal = f.nominal.sections(0.06)
    assert all(m.sections(0.06).shape != nominal.shape
               or not np.allclose(_sorted_rows(m.sections(0.06)), _sorted_rows(nominal),
                                  atol=1e-4) for m, _ in draws)
    again = f.sample(np.random.default_rng(7))[1]
    assert again["params"] == draws[0][1]["params"]


# ------------------------------------------------------------------ the world ----------------
def test_tilted_scan_plane_hits_the_floor_and_low_boards():
    spec = load_scanner("nanoscan3")
    pal = PalletInstance("epal-800", Pose2(2.5, 0.0, 0.0))
    flat = Scene("t", [pal], [box("wall", 6.0, 0, 0, 0.2, 12, 2)])
    r0, i0 = flat.scan(spec, noise=False)
    tilted = Scene("t", [pal], [box("wall", 6.0, 0, 0, 0.2, 12, 2)], laser_pitch=1e-12)
    r1, i1 = tilted.scan(spec, noise=False)
    both = np.isfinite(r0)
    assert np.array_equal(i0, i1) and np.allclose(r0[both], r1[both])
    pitch = np.radians(0.8)  # ahead, the plane reaches the floor at h / sin(pitch)
    down = Scene("t", [], [], laser_pitch=pitch)
    r, ids = down.scan(spec, noise=False)
    ahead = np.abs(spec.angles()) < 0.01
    assert np.all(ids[ahead] == FLOOR)
    assert np.allclose(r[ahead], 0.06 / np.sin(pitch) / np.cos(spec.angles()[ahead]),
                       rtol=1e-3)
    # low at an oblique pallet (2.5 m): beams through the pockets hit the bottom boards' sides,
    # points that no block outline explains
    oblique = PalletInstance("epal-800", Pose2(2.5, 0.0, np.radians(25)))
    segs = model_segments_P(oblique.model, 0.06)

    def off_blocks(scene):
        r, ids = scene.scan(spec, noise=False)
        a = spec.angles()[ids == 0]
        p = np.stack([r[ids == 0] * np.cos(a), r[ids == 0] * np.sin(a)], 1)
        from rlpf.geometry import point_segment_distance, segments_in_L
        return int(np.sum(point_segment_distance(p, segments_in_L(segs, oblique.X_WP)) > 0.01))

    assert off_blocks(Scene("t", [oblique], [])) == 0
    low = Scene("t", [oblique], [], laser_height=0.05, laser_pitch=np.arcsin(0.035 / 2.5))
    assert off_blocks(low) >= 3


def test_scene_round_trip_keeps_the_as_built_pallet_and_tilt(tmp_path):
    rng = np.random.default_rng(1)
    pal = as_built_pallet(rng, "block-1200x800-800", Pose2(2.0, 0.1, 0.05))
    sc = Scene("t", [pal], [], laser_pitch=0.003, laser_roll=-0.002)
    path = tmp_path / "scene.json"
    sc.save(path)
    back = Scene.load(path)
    assert back.laser_pitch == 0.003 and back.laser_roll == -0.002
    assert np.allclose(back.pallets[0].model.sections(0.06), pal.model.sections(0.06))


# ------------------------------------------------------------------ the finder ---------------
FAMILY_FINDER = ("block-1200x800-800",)


def _scan(scene: Scene, spec, seed: int):
    r, _ = scene.scan(spec, np.random.default_rng(seed))
    return LaserScan.from_spec(spec, r)


def test_a_pallet_of_another_design_is_found_and_its_geometry_estimated():
    """A 1200 x 800 block pallet far from the EPAL drawing (100 mm blocks, 90 mm deep): the
    EPAL drawing does not accept it, the family does, with its block sizes."""
    spec = load_scanner("nanoscan3")
    f = find_family_face("block-1200x800-800")
    design = {"row_depth_outer": 0.09, "row_depth_middle": 0.09, "column_width_outer": 0.08,
              "column_width_centre": 0.095, "middle_row_offset": 0.02}
    d = {k: (v.lo + v.hi) / 2 for k, v in f.family.ranges.items()} | design
    from models.pallet_family import _outline_dict

    built = {"family": "block-1200x800", "face": "800", "params": d, "damage": [],
             "dict": _outline_dict(f.family, d)}
    epal = PalletFinder(["epal-800"], spec)
    fam = PalletFinder(list(FAMILY_FINDER), spec)
    found, epal_found, errs = 0, 0, []
    for k in range(6):
        X = Pose2(2.0 + 0.3 * k, 0.1 * (k - 3), np.radians(-8 + 3 * k))
        sc = Scene("t", [PalletInstance("block-1200x800-800", X, built)],
                   [box("wall", 5.5, 0, 0, 0.2, 12, 2)])
        scan = _scan(sc, spec, k)
        e_res = epal.find(scan)  # found = a detection, or a coarse pallet (too uncertain to
        # fork from: at 3.5 m on the nanoScan3's 0.5 deg beams)
        epal_found += any(np.hypot(q.X_LP.x - X.x, q.X_LP.y - X.y) < 0.05
                          for q in e_res.detections + e_res.coarse)
        res = fam.find(scan)
        hit = [q for q in res.detections + res.coarse
               if np.hypot(q.X_LP.x - X.x, q.X_LP.y - X.y) < 0.05]
        if hit:
            found += 1
            c = next(c for c in res.candidates if c.X_LP is hit[0].X_LP)
            est = dict(c.design)
            errs.append([abs(est[k2] - design[k2]) for k2 in ("column_width_outer",
                                                              "row_depth_outer")])
            limit = np.radians(1.0) if hit[0].status == "accepted" else 3 * np.sqrt(
                hit[0].covariance[2, 2])
            assert abs(float(hit[0].X_LP.yaw - X.yaw)) < limit
    assert found >= 5 and epal_found <= 1
    assert np.median(np.array(errs), axis=0).max() < 0.015  # block sizes to 15 mm


def test_grazed_bottom_boards_are_not_pocket_conflicts():
    """A scan plane that reaches the bottom boards' height between the front and middle rows
    (pitch on an uneven floor) returns points on the boards' sides in the pockets. With the
    height band (the default) they are not pocket conflicts; a finder that assumes a level
    plane (no tilt) rejects the pallet for them."""
    spec = load_scanner("nanoscan3")
    X = Pose2(3.0, 0.0, np.radians(14))
    sc = Scene("t", [PalletInstance("epal-800", X)], [box("wall", 6.0, 0, 0, 0.2, 12, 2)],
               laser_height=0.05, laser_pitch=np.arcsin(0.0088))
    scan = _scan(sc, spec, 2)

    def near(finder):
        res = finder.find(scan)
        return [c for c in res.candidates if c.fit is not None
                and np.hypot(c.X_LP.x - X.x, c.X_LP.y - X.y) < 0.05]

    level = near(PalletFinder(["epal-800"], spec, FinderConfig(laser_tilt_max_deg=0.0,
                                                               laser_height_tolerance=0.0)))
    assert any("pockets must be free" in c.reason for c in level)
    banded = near(PalletFinder(["epal-800"], spec))
    assert banded and not any("pockets must be free" in c.reason for c in banded)


def test_a_blocked_face_is_reported_blocked_never_dockable():
    """A box in the approach corridor, seen past the face: the pallet is reported blocked."""
    spec = load_scanner("nanoscan3")
    finder = PalletFinder(["epal-800"], spec)
    X = Pose2(3.0, 1.2, 0.0)
    c = X @ np.array([-0.6, 0.33])
    obstacle = box("box", float(c[0]), float(c[1]), 0.0, 0.12, 0.12, 0.5)
    wall = box("wall", 6.0, 0, 0, 0.2, 12, 2)
    r_free = finder.find(_scan(Scene("t", [PalletInstance("epal-800", X)], [wall]), spec, 1))
    assert any(np.hypot(d.X_LP.x - X.x, d.X_LP.y - X.y) < 0.05 for d in r_free.detections)
    res = finder.find(_scan(Scene("t", [PalletInstance("epal-800", X)], [wall, obstacle]),
                            spec, 1))
    assert not any(np.hypot(d.X_LP.x - X.x, d.X_LP.y - X.y) < 0.3 for d in res.detections)
    assert any(d.status == BLOCKED and np.hypot(d.X_LP.x - X.x, d.X_LP.y - X.y) < 0.05
               for d in res.blocked)
    assert res.to_dict()["blocked"][0]["status"] == "blocked"


def test_two_templates_converging_to_one_pose_give_one_detection(monkeypatch):
    """Two template candidates of the same face whose yaws differ by more than
    duplicate_angle_deg fit to the same pose: one detection, the other a duplicate."""
    spec = load_scanner("nanoscan3")
    finder = PalletFinder(["epal-800"], spec, FinderConfig(fit_coarse_scales=(0.3, 0.1)))
    X = Pose2(2.5, 0.05, np.radians(5))
    sc = Scene("t", [PalletInstance("epal-800", X)], [box("wall", 6.0, 0, 0, 0.2, 12, 2)])
    scan = _scan(sc, spec, 4)

    def two(grid, lines, ctx):
        return [Candidate("epal-800", Pose2(X.x, X.y, X.yaw + np.radians(d)), 0.9 - 0.01 * i,
                          X.yaw) for i, d in enumerate((-6.0, 6.0))]

    monkeypatch.setattr(finder, "_match", two)
    res = finder.find(scan)
    fitted = [c for c in res.candidates if c.fit is not None]
    assert len(fitted) == 2
    assert abs(float(fitted[0].X_LP.yaw - fitted[1].X_LP.yaw)) < np.radians(1)
    close = [d for d in res.detections if np.hypot(d.X_LP.x - X.x, d.X_LP.y - X.y) < 0.05]
    assert len(close) == 1
    assert any("duplicate" in c.reason for c in fitted)


def test_local_lines_find_a_sparse_far_face_among_walls_and_clutter():
    """An S300 at 3.7 m sees 3-5 points per block; walls and posts hold many more points. The
    face line must be among the candidate lines (a global top-12 by votes lost it)."""
    spec = load_scanner("s300")
    X = Pose2(3.7, 0.3, np.radians(-6))
    obs = [box("wall", 5.5, 0, 0, 0.2, 14, 2), box("wall", 2.5, 3.0, 0, 6.0, 0.2, 2),
           box("wall", 2.5, -3.0, 0, 6.0, 0.2, 2)]
    obs += [box("post", 1.5 + 0.5 * i, 2.2 * (-1) ** i, 0.3 * i, 0.3, 0.3, 1.0)
            for i in range(8)]
    sc = Scene("t", [PalletInstance("epal-800", X)], obs)
    scan = _scan(sc, spec, 0)
    pts, _ = scan.points()
    cfg = FinderConfig()
    pts = pts[(pts[:, 0] > cfg.roi_x[0]) & (pts[:, 0] < cfg.roi_x[1])]
    lines = find_face_lines_local(pts, cfg, spec.noise.range_sigma, spec.angle_increment,
                                  0.4, 0.3)
    face = [ln for ln in lines if abs(float(ln.normal_angle - X.yaw)) < np.radians(2)
            and abs(ln.c - float(np.array([np.cos(ln.normal_angle), np.sin(ln.normal_angle)])
                                 @ X.translation())) < 0.04]
    assert face


def test_family_segments_match_the_drawings_segments():
    f = find_family_face("epal1-800")
    from rlpf.design import DesignSpace

    space = DesignSpace.of(f, 0.06)
    d = tuple(sorted({"row_depth_outer": 0.145}.items()))
    a = space.segments(d).reshape(-1, 4)
    b = model_segments_P(load_pallet("epal-800"), 0.06).reshape(-1, 4)
    assert np.allclose(_sorted_rows(a), _sorted_rows(b), atol=1e-9)


def test_one_geometry_per_tracked_pallet_across_scans():
    """A DesignTrack fuses the design estimates of one pallet over scans; once settled, the
    finder keeps that geometry for the pallet (no new search) and still finds it."""
    from rlpf.design import DesignTrack

    spec = load_scanner("nanoscan3")
    finder = PalletFinder(list(FAMILY_FINDER), spec)
    pal = as_built_pallet(np.random.default_rng(5), "block-1200x800-800", Pose2(0, 0, 0),
                          worn=False)
    truth = pal.built["params"]
    track = DesignTrack()
    singles = []
    for k in range(5):
        X = Pose2(3.2 - 0.3 * k, 0.2 - 0.1 * k, np.radians(10 - 4 * k))
        sc = Scene("t", [PalletInstance(pal.model_name, X, pal.built)],
                   [box("wall", 6.0, 0, 0, 0.2, 12, 2)])
        res = finder.find(_scan(sc, spec, k), geometry={FAMILY_FINDER[0]: track})
        c = next(c for c in res.candidates if c.X_LP is not None and c.fit is not None
                 and np.hypot(c.X_LP.x - X.x, c.X_LP.y - X.y) < 0.05)
        assert c.status == ACCEPTED
        if track.settled:
            assert c.design == track.geometry()  # kept, not searched again
        else:
            singles.append(abs(dict(c.design)["column_width_outer"]
                               - truth["column_width_outer"]))
            track.update(c.design, c.design_var)
    fused = abs(track.mean["column_width_outer"] - truth["column_width_outer"])
    assert track.settled and fused <= max(singles) + 1e-9


def test_detect_defaults_to_the_family_and_skips_bad_lines_on_request(tmp_path, capsys):
    """detect looks for the 1200 x 800 family by default; with --skip-bad a bad line of a
    .jsonl is reported with its file:line and the other scans are still detected."""
    import json

    from sim.cli import main

    spec = load_scanner("nanoscan3")
    X = Pose2(2.5, 0.1, np.radians(6))
    pal = as_built_pallet(np.random.default_rng(2), "block-1200x800-800", X, worn=False)
    sc = Scene("t", [pal], [box("wall", 6.0, 0, 0, 0.2, 12, 2)])
    line = json.dumps(_scan(sc, spec, 0).to_dict())
    f = tmp_path / "scans.jsonl"
    f.write_text(line + "\n{not json\n" + line + "\n")
    assert main(["detect", str(f), "--sensor", "nanoscan3"]) == 2
    assert f"{f}:2" in capsys.readouterr().err
    assert main(["detect", str(f), "--sensor", "nanoscan3", "--skip-bad"]) == 0
    out = capsys.readouterr()
    docs = [json.loads(s) for s in out.out.splitlines()]
    assert len(docs) == 2 and f"{f}:2" in out.err
    for d in docs:
        assert any(q["pallet"] == "block-1200x800-800" and abs(q["x"] - X.x) < 0.05
                   for q in d["detections"])


def test_polish_and_its_least_squares_peer_reach_the_same_pose_and_design():
    """The joint Gauss-Newton polish and scipy's least_squares on the same residuals, from the
    bank's estimate at a pose 1 cm / 0.3 deg off, on a noise-free scan of another design: both
    land near the truth and near each other."""
    from rlpf.design import DesignSpace, _key, polish, polish_least_squares
    from rlpf.geometry import predicted_ranges

    f = find_family_face("block-1200x800-800")
    space = DesignSpace.of(f, 0.07)
    truth = {"row_depth_outer": 0.12, "row_depth_middle": 0.13, "column_width_outer": 0.12,
             "column_width_centre": 0.13, "middle_row_offset": 0.01}
    X = Pose2(2.2, 0.1, np.radians(6.0))
    spec = load_scanner("nanoscan3")
    angles = LaserScan.from_spec(spec, np.full(spec.num_beams, np.inf)).angles()
    ranges, _ = predicted_ranges(space.segments(_key(truth)), X, angles)
    start = X @ Pose2(0.01, -0.01, np.radians(0.3))
    nominal = _key({k: f.family.ranges[k].nominal for k in truth})
    bank, _, start = space.estimate(start, nominal, ranges, angles, 0.03)
    out = [p(space, bank, start, ranges, angles, 0.008, 0.03)
           for p in (polish, polish_least_squares)]
    for Xp, d in out:
        assert np.hypot(Xp.x - X.x, Xp.y - X.y) < 0.006
        assert abs(Xp.yaw - X.yaw) < np.radians(0.3)
        assert abs(dict(d)["column_width_outer"] - truth["column_width_outer"]) < 0.01
    assert np.hypot(out[0][0].x - out[1][0].x, out[0][0].y - out[1][0].y) < 0.006


def test_polish_and_covariance_survive_scans_that_do_not_determine_the_pose():
    """A handful of beams on one block face (the pose along the face and the design are not
    observed): the polish takes minimum-norm steps instead of raising, and the marginal
    covariance is finite or NaN (then the finder rejects the fit), never an exception."""
    from rlpf.design import DesignSpace, _key, design_marginal_covariance, polish
    from rlpf.geometry import predicted_ranges

    f = find_family_face("block-1200x800-800")
    space = DesignSpace.of(f, 0.07)
    nominal = _key({k: f.family.ranges[k].nominal for k in f.family.ranges
                    if k in dict(space.first_looks()[1])})
    X = Pose2(2.0, 0.0, 0.0)
    spec = load_scanner("nanoscan3")
    angles = LaserScan.from_spec(spec, np.full(spec.num_beams, np.inf)).angles()
    full, hit = predicted_ranges(space.segments(nominal), X, angles)
    rng = np.random.default_rng(3)
    for n in (3, 4, 6):
        on = np.flatnonzero(np.isfinite(full))
        keep = on[len(on) // 2: len(on) // 2 + n]
        ranges = np.full(len(angles), np.inf)
        ranges[keep] = full[keep] + rng.normal(0, 0.005, n)
        Xp, d = polish(space, nominal, X, ranges, angles, 0.008, 0.03)
        assert np.all(np.isfinite(Xp.to_array())) and set(dict(d)) == set(dict(nominal))
        cov, _ = design_marginal_covariance(space, d, Xp, ranges, angles, 0.008, 0.03,
                                            np.eye(3) * 1e6)
        assert cov.shape == (3, 3)


def test_a_face_running_on_past_the_model_flags_a_shifted_fit():
    """Scan points of a pallet's entry face: at the true pose none lie past the model's face
    ends; at a pose 3 cm along the face (a row-shifted fit) some do."""
    from rlpf.design import DesignSpace
    from rlpf.geometry import predicted_ranges
    from rlpf.pcp import face_overrun

    spec = load_scanner("warehouse-log-0.25deg")
    space = DesignSpace.of(find_family_face("block-1200x800-1200"), 0.07)
    X = Pose2(2.0, 0.1, np.radians(10.0))
    angles = LaserScan.from_spec(spec, np.full(spec.num_beams, np.inf)).angles()
    r, _ = predicted_ranges(space.segments(()), X, angles)
    rng = np.random.default_rng(2)
    ok = np.isfinite(r)
    rr = r[ok] + rng.normal(0, spec.noise.range_sigma, ok.sum())
    pts = np.stack([rr * np.cos(angles[ok]), rr * np.sin(angles[ok])], axis=1)
    spacing = spec.angle_increment * np.hypot(X.x, X.y)
    m = space.model(())
    assert face_overrun(X, pts, m, spec.noise.range_sigma, spacing) == 0
    for dy in (-0.03, 0.03):
        shifted = X @ Pose2(0.0, dy, 0.0)
        assert face_overrun(shifted, pts, m, spec.noise.range_sigma, spacing) >= 1


def test_as_built_block_sides_move_by_the_family_tolerance():
    """Each side of each block is off its design position by the family's tolerance (1 sd),
    each on its own (clipped at 3 sd): measured over 150 pallets as built (no wear)."""
    f = find_family_face("block-1200x800-800")
    rng = np.random.default_rng(11)
    offsets = []
    for _ in range(150):
        m, rec = f.sample(rng, worn=False)
        ref = f.design(rec["params"])
        for b, r in zip(m.blocks(), ref.blocks(), strict=True):
            offsets += [b.x[0] - r.x[0], b.x[1] - r.x[1], b.y[0] - r.y[0], b.y[1] - r.y[1]]
    sd = float(np.std(offsets))
    tol = f.family.block_tolerance
    assert 0.9 * tol < sd < 1.05 * tol, (sd, tol)  # a clipped normal: sd 0.986 tol
    assert abs(float(np.mean(offsets))) < 0.1 * tol
