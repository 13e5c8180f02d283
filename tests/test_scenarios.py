"""The scenario catalogue builds, scans and round-trips; scans and their files."""

import json

import numpy as np
import pytest

from models.errors import InvalidScanError, ScenarioError, UnknownModelError
from models.frames import Pose2
from models.scanner import load_scanner
from rlpf.laserscan import LaserScan, read_scan, read_scans, write_scan
from sim.cli import main
from sim.scenarios import build_scenario, random_scenario, scenario_names
from sim.world import Scene


@pytest.mark.parametrize("name", scenario_names())
def test_every_scenario_builds_scans_and_round_trips(name, tmp_path):
    scene = build_scenario(name, seed=3)
    spec = load_scanner("s300")
    r, ids = scene.scan(spec, np.random.default_rng(0))
    assert r.shape == (541,)
    labels = scene.object_labels()
    hit_pallets = {labels[i] for i in ids[ids >= 0] if labels[i].startswith("pallet")}
    assert len(hit_pallets) == len(scene.pallets)  # every pallet is seen
    f = tmp_path / "scene.json"
    scene.save(f)
    again = Scene.load(f)
    assert again.to_dict() == scene.to_dict()
    for i in range(len(scene.pallets)):
        assert again.X_LP(i) == scene.X_LP(i)
    r2, _ = again.scan(spec, noise=False)
    r1, _ = scene.scan(spec, noise=False)
    np.testing.assert_array_equal(r1, r2)
    assert build_scenario(name, seed=3).to_dict() == scene.to_dict()  # seeded


def test_random_generator_covers_classes_with_ground_truth():
    classes = set()
    for seed in range(60):
        s = random_scenario(seed)
        classes.add(s.tags[0])
        for p in s.pallets:
            assert 1.5 < np.hypot(p.X_WP.x, p.X_WP.y) < 6.0
            assert abs(np.degrees(p.X_WP.yaw)) <= 20
    assert {"single", "two", "disturber", "fallen", "industrial", "laboratory"} <= classes


def test_scenario_errors(tmp_path):
    with pytest.raises(UnknownModelError):
        build_scenario("no-such-scenario")
    with pytest.raises(ScenarioError):
        random_scenario(0, classes=["nope"])
    f = tmp_path / "bad.json"
    f.write_text(json.dumps({"name": "x", "pallets": [{"model": "epal-800"}]}))
    with pytest.raises(ScenarioError, match="malformed"):
        Scene.load(f)


def scan_dict(**over):
    d = {"angle_min": -1.0, "angle_increment": 0.01, "range_min": 0.1, "range_max": 30.0,
         "ranges": [1.0, None, 2.0]}
    d.update(over)
    return d


def test_scan_file_round_trip(tmp_path):
    spec = load_scanner("s300")
    scene = build_scenario("two-pallets", 1)
    r, _ = scene.scan(spec, np.random.default_rng(0))
    scan = LaserScan.from_spec(spec, r, stamp=12.5, meta={"scenario": "two-pallets"})
    f = tmp_path / "s.json"
    write_scan(scan, f)
    back = read_scan(f)
    np.testing.assert_array_equal(back.ranges, scan.ranges)
    assert back.angle_min == scan.angle_min and back.stamp == 12.5
    assert back.counts() == scan.counts()
    with pytest.raises(Exception, match="exists"):
        write_scan(scan, f)
    jl = tmp_path / "s.jsonl"
    jl.write_text("\n".join(json.dumps(scan.to_dict()) for _ in range(3)) + "\n")
    assert len(list(read_scans(jl))) == 3


@pytest.mark.parametrize("over,msg", [
    ({"ranges": [1.0, -0.5]}, "negative range"),
    ({"angle_increment": -0.01}, "angle_increment"),
    ({"range_min": 5.0, "range_max": 1.0}, "range_min"),
    ({"ranges": []}, "non-empty"),
    ({"ranges": [1.0, "x"]}, "not a number"),
    ({"intensities": [1.0]}, "intensities"),
    ({"angle_max": 3.0}, "angle_max"),
])
def test_invalid_scans(tmp_path, over, msg):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(scan_dict(**over)))
    with pytest.raises(InvalidScanError, match=msg):
        read_scan(f)


def test_invalid_scan_files(tmp_path):
    f = tmp_path / "bad.json"
    d = scan_dict()
    del d["ranges"]
    f.write_text(json.dumps(d))
    with pytest.raises(InvalidScanError, match="missing"):
        read_scan(f)
    f.write_text('{"angle_min": 0, "angle_increment": 0.1, "range_min": 0, "range_max": 5,'
                 ' "ranges": [1.0, NaN]}')
    with pytest.raises(InvalidScanError, match="NaN"):
        read_scan(f)
    f.write_text("{not json")
    with pytest.raises(InvalidScanError, match="JSON"):
        read_scan(f)


def test_invalid_beams_are_dropped_and_counted():
    s = LaserScan(-0.5, 0.5, 0.2, 10.0, np.array([1.0, np.nan, np.inf, 0.1, 11.0, 2.0]))
    c = s.counts()
    assert c == {"beams": 6, "valid": 2, "no_return": 1, "nan": 1, "out_of_limits": 2}
    pts, idx = s.points()
    np.testing.assert_array_equal(idx, [0, 5])
    np.testing.assert_allclose(pts[1], [2.0 * np.cos(2.0), 2.0 * np.sin(2.0)])


def test_cli_scan_and_scenario(tmp_path, capsys):
    out = tmp_path / "scan.json"
    png = tmp_path / "scan.png"
    assert main(["scan", "--scenario", "single-pallet", "--out", str(out),
                 "--png", str(png)]) == 0
    scan = read_scan(out)
    assert scan.num_beams == 541 and png.stat().st_size > 10000
    truth = scan.meta["ground_truth_X_LP"][0]
    assert truth["x"] == pytest.approx(3.0) and truth["yaw"] == 0.0
    assert main(["scan", "--scenario", "single-pallet", "--out", str(out)]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert main(["scan", "--scenario", "nope", "--out", str(tmp_path / "x.json")]) == 2
    assert main(["scan", "--sensor", "lms9", "--out", str(tmp_path / "y.json")]) == 2
    assert main(["scenario", "show", "fallen-object", "--seed", "2"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["pallets"] and shown["name"] == "fallen-object"


def test_docking_worlds_are_built_not_the_finders_drawing():
    """Every docking scenario's EPALs are built from the epal1 family (the finder keeps the
    drawing's name): a different object, off the drawing by the standard's tolerances, and the
    same for the same seed."""
    from models.pallet import load_pallet
    from models.pallet_family import TOLERANCE_SIGMAS, find_family_face
    from models.vehicle import load_vehicle
    from sim.closed_loop.laser import default_X_VL
    from sim.closed_loop.scenario import bench_scenario, from_catalogue

    spec = load_vehicle("reference-forklift")
    drawing = load_pallet("epal-800")
    for make in (lambda s: from_catalogue("single-pallet", s, spec, default_X_VL(spec)),
                 lambda s: bench_scenario(s, spec), lambda s: bench_scenario(s + 1, spec)):
        a, b = make(3), make(3)
        for p, q in zip(a.scene.pallets, b.scene.pallets, strict=True):
            assert p.model_name == "epal-800" and p.built is not None
            assert p.built["family"] == "epal1" and p.built == q.built
            m = p.model
            assert m is not drawing and m.raw["blocks"] != drawing.raw["blocks"]
            # the family's footprint range (+-3 mm), and the blocks at either end each off by
            # at most 3 sd of their tolerance
            fam = find_family_face("epal1-800").family
            off = (fam.ranges["length"].hi - fam.ranges["length"].lo) / 2 + (
                2 * TOLERANCE_SIGMAS * fam.block_tolerance) + 1e-9
            assert abs(m.length - drawing.length) < off and abs(m.width - drawing.width) < off
        assert make(4).scene.pallets[0].built != a.scene.pallets[0].built


def test_bench_obstacles_are_clear_of_the_truck_at_its_start():
    """No obstacle-class trial starts with its drum, box or post within START_CLEARANCE of
    the truck's body or forks (bench seed 233 began with a fork in a drum); its corners are
    checked, not just its centre."""
    from models.vehicle import load_vehicle
    from sim.closed_loop import clearance
    from sim.closed_loop.scenario import START_CLEARANCE, bench_class, bench_scenario

    spec = load_vehicle("reference-forklift")
    boxes = [b for _, b in clearance.footprint_boxes(spec, START_CLEARANCE - 1e-6)]
    seeds = [s for s in range(400) if bench_class(s) == "obstacle"]
    assert len(seeds) == 80
    for s in seeds:
        sc = bench_scenario(s, spec)
        assert sc.X_WV0 == Pose2()
        for sol in sc.scene.obstacles[0].solids:
            if sol.shape == "cylinder":
                r = sol.size[0]
                pts = sol.X_WS @ (r * np.stack([np.cos(t := np.linspace(0, 2 * np.pi, 32)),
                                                np.sin(t)], axis=1))
            else:
                hx, hy = sol.size[0] / 2, sol.size[1] / 2
                pts = sol.X_WS @ np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy],
                                           [0.0, 0.0]])
            for b in boxes:
                inside = ((pts[:, 0] > b[0]) & (pts[:, 0] < b[1]) & (pts[:, 1] > b[2])
                          & (pts[:, 1] < b[3]))
                assert not inside.any(), (s, b)
