"""ROS logs in and out (sim.io.rosbag, ``detect LOG``): the same detections from a ROS 1 bag,
a ROS 2 bag (sqlite3 and mcap storage) and an MCAP file as from the JSONL of the same scans;
images paired with scans by stamp; detections written as PoseWithCovarianceStamped beside the
input topics; typed errors naming file and topic for bad logs."""

import json

import numpy as np
import pytest

from models.frames import Pose2
from models.scanner import load_scanner
from rlpf.laserscan import LaserScan
from sim.cli import main
from sim.io.rosbag import (
    COMPRESSED_TYPE,
    IMAGE_TYPE,
    POSE_TYPE,
    SCAN_TYPE,
    LogWriter,
    RosLogError,
    header,
    image_to_msg,
    read_poses,
    scan_ns,
    scan_to_msg,
    scans_with_images,
    typestore,
)
from sim.scenarios import build_scenario

SPEC = load_scanner("s300")
T0 = 1_734_000_000_000_000_000  # ns: stamps of a real log's epoch
PERIOD = 80_000_000  # ns, the S300's 12.5 Hz


def sim_scans(n: int = 2) -> list[LaserScan]:
    """Simulated scans of a pallet as a driver would log them: float32 ranges, epoch
    stamps (ns kept in meta), frame 'laser_front'."""
    sc = build_scenario("single-pallet-angled", seed=0)
    # seen from 2.3 m nearer than the scene's laser: at 1.7 m the S300 gives a pose precise
    # enough to fork from (a detection, not a coarse pallet)
    sc.X_WL = sc.X_WL @ Pose2(2.3, 0.0, 0.0)
    rng = np.random.default_rng(5)
    f32 = [float(np.float32(v)) for v in (SPEC.angle_min, SPEC.angle_increment,
                                          SPEC.range_min, SPEC.range_max, SPEC.scan_period)]
    out = []
    for k in range(n):
        r, _ = sc.scan(SPEC, rng)
        ns = T0 + k * PERIOD
        out.append(LaserScan(*f32[:4], r.astype(np.float32).astype(float), None, ns * 1e-9,
                             "laser_front", 0.0, f32[4], {"stamp_ns": ns}))
    return out


def write_log(path, scans, images=(), storage=None) -> None:
    """Scans (and (ns, RGB) images on /camera/image_raw) into a log at ``path``; ``storage
    ='mcap'`` writes a ROS 2 bag directory with mcap storage (rosbags' writer directly)."""
    if storage == "mcap":
        from rosbags.rosbag2 import StoragePlugin, Writer

        store = typestore(False)
        with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            c = w.add_connection("/scan", SCAN_TYPE, typestore=store)
            for s in scans:
                w.write(c, scan_ns(s), store.serialize_cdr(scan_to_msg(s, store), SCAN_TYPE))
        return
    with LogWriter(path) as w:
        for s in scans:
            w.write("/scan", SCAN_TYPE, scan_ns(s), scan_to_msg(s, w.store))
        for ns, img in images:
            w.write("/camera/image_raw", IMAGE_TYPE, ns, image_to_msg(img, w.store, ns))


def detect_lines(capsys, *argv) -> list[dict]:
    assert main(["detect", *map(str, argv)]) == 0
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


@pytest.fixture(scope="module")
def scans():
    return sim_scans()


@pytest.fixture(scope="module")
def jsonl_lines(scans, tmp_path_factory):
    f = tmp_path_factory.mktemp("jsonl") / "scans.jsonl"
    f.write_text("".join(json.dumps(s.to_dict()) + "\n" for s in scans))
    return f


@pytest.fixture(scope="module")
def want(jsonl_lines):
    """detect's lines for the JSONL of the scans."""
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["detect", str(jsonl_lines)]) == 0
    return [json.loads(line) for line in buf.getvalue().splitlines()]


@pytest.mark.parametrize("name,storage", [("run.bag", None), ("run.mcap", None),
                                          ("run_sqlite", None), ("run_mcapdir", "mcap")])
def test_logs_give_the_detections_of_the_jsonl(tmp_path, capsys, scans, want, name, storage):
    assert sum(len(w["detections"]) for w in want) >= 1  # the pallet is found
    log = tmp_path / name
    write_log(log, scans, storage=storage)
    got = detect_lines(capsys, log, "--topic", "/scan")
    assert len(got) == len(want)
    for g, w, s in zip(got, want, scans, strict=True):
        assert g["detections"] == w["detections"]
        assert g["stamp_ns"] == s.meta["stamp_ns"] and g["frame_id"] == "laser_front"
        assert g["stamp"] == w["stamp"]


def test_detect_writes_a_log_with_the_input_topics_and_the_detections(tmp_path, capsys,
                                                                     scans, want):
    src, out = tmp_path / "in.mcap", tmp_path / "out.mcap"
    write_log(src, scans, [(T0, np.zeros((4, 6, 3), np.uint8))])
    assert main(["detect", str(src), "--out", str(out)]) == 0
    poses = read_poses(out, "/rlpf/detections")
    dets = [(s.meta["stamp_ns"], d) for s, w in zip(scans, want, strict=True)
            for d in w["detections"]]
    assert len(poses) == len(dets)
    for p, (ns, d) in zip(poses, dets, strict=True):
        assert p["stamp_ns"] == ns and p["frame_id"] == "laser_front"
        assert (p["x"], p["y"]) == (d["x"], d["y"]) and p["yaw"] == pytest.approx(d["yaw"],
                                                                                  abs=1e-12)
        assert np.allclose(p["covariance"], d["covariance"], rtol=1e-12, atol=0)
    # the input's topics are there too, and the stamps of the scans
    assert [s.meta["stamp_ns"] for s, _ in scans_with_images(out, "/scan")] == [
        s.meta["stamp_ns"] for s in scans]
    assert len(list(scans_with_images(out, "/scan", "/camera/image_raw"))) == len(scans)
    # never over an existing output; a ROS 1 output of a ROS 2 log is refused up front
    assert main(["detect", str(src), "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["detect", str(src), "--out", str(tmp_path / "x.bag")]) == 2
    assert "ROS 2" in capsys.readouterr().err
    # a JSONL output: the lines of stdout
    jl = tmp_path / "det.jsonl"
    assert main(["detect", str(src), "--out", str(jl)]) == 0
    assert [json.loads(x)["detections"] for x in jl.read_text().splitlines()] == [
        w["detections"] for w in want]


def test_images_are_paired_with_scans_by_stamp(tmp_path):
    """Scans at 12.5 Hz, images at 30 Hz offset by 11 ms, each image's pixels its index: a
    scan gets the nearest image; none within max_dt gives None; rgb8, bgr8, mono8 and PNG
    compressed images decode to the same RGB."""
    scans = [LaserScan.from_spec(SPEC, np.full(SPEC.num_beams, 3.0), stamp=0.0)
             for _ in range(5)]
    scans = [LaserScan(s.angle_min, s.angle_increment, s.range_min, s.range_max, s.ranges,
                       stamp=(T0 + k * PERIOD) * 1e-9, meta={"stamp_ns": T0 + k * PERIOD})
             for k, s in enumerate(scans)]
    period = 33_333_333
    imgs = [(T0 + 11_000_000 + k * period, np.full((4, 6, 3), k, np.uint8)) for k in range(12)]
    log = tmp_path / "cam.mcap"
    write_log(log, scans, imgs)
    got = list(scans_with_images(log, "/scan", "/camera/image_raw", max_dt=0.02))
    assert len(got) == 5
    for s, im in got:
        ns = s.meta["stamp_ns"]
        k = int(np.argmin([abs(t - ns) for t, _ in imgs]))
        assert im is not None and im.stamp_ns == imgs[k][0] and im.image[0, 0, 0] == k
    far = list(scans_with_images(log, "/scan", "/camera/image_raw", max_dt=0.001))
    assert len(far) == 5 and all(im is None for _, im in far)
    # encodings
    import cv2

    from sim.io.rosbag import image_from_msg

    store = typestore(False)
    rgb = np.random.default_rng(0).integers(0, 255, (5, 7, 3)).astype(np.uint8)
    T = store.types
    h = header(store, 0, "cam")
    bgr = T[IMAGE_TYPE](header=h, height=5, width=7, encoding="bgr8", is_bigendian=0,
                        step=24, data=np.pad(rgb[:, :, ::-1].reshape(5, 21),
                                             ((0, 0), (0, 3))).ravel())
    assert np.array_equal(image_from_msg(bgr, IMAGE_TYPE, "x"), rgb)
    mono = T[IMAGE_TYPE](header=h, height=5, width=7, encoding="mono8", is_bigendian=0,
                         step=7, data=rgb[:, :, 0].ravel())
    assert np.array_equal(image_from_msg(mono, IMAGE_TYPE, "x"),
                          np.repeat(rgb[:, :, :1], 3, axis=2))
    png = T[COMPRESSED_TYPE](header=h, format="png",
                             data=np.frombuffer(cv2.imencode(".png", rgb[:, :, ::-1])[1],
                                                np.uint8))
    assert np.array_equal(image_from_msg(png, COMPRESSED_TYPE, "x"), rgb)
    from models.errors import InvalidImageError

    with pytest.raises(InvalidImageError, match="encoding '16UC1'"):
        image_from_msg(T[IMAGE_TYPE](header=h, height=5, width=7, encoding="16UC1",
                                     is_bigendian=0, step=14, data=np.zeros(70, np.uint8)),
                       IMAGE_TYPE, "x")


def test_image_topic_feeds_the_camera_consensus_as_an_image_file(tmp_path, capsys):
    """The image of a log reaches the consensus as the same pixels as the PNG file."""
    import cv2

    from sim.camera import CameraRenderer

    sc = build_scenario("single-pallet", 1)  # was ambiguous for the laser alone
    r, _ = sc.scan(SPEC, np.random.default_rng(1))
    f32 = [float(np.float32(v)) for v in (SPEC.angle_min, SPEC.angle_increment,
                                          SPEC.range_min, SPEC.range_max)]
    scan = LaserScan(*f32, r.astype(np.float32).astype(float), stamp=T0 * 1e-9,
                     meta={"stamp_ns": T0})
    img = CameraRenderer("default-640x480").render(sc)
    f, png, log = tmp_path / "s.jsonl", tmp_path / "i.png", tmp_path / "l.bag"
    f.write_text(json.dumps(scan.to_dict()) + "\n")
    cv2.imwrite(str(png), img[:, :, ::-1])
    write_log(log, [scan], [(T0 + 10_000_000, img)])
    want = detect_lines(capsys, f, "--image", png, "--camera", "default-640x480")[0]
    got = detect_lines(capsys, log, "--image-topic", "/camera/image_raw", "--camera",
                       "default-640x480")[0]
    assert got["image_stamp_ns"] == T0 + 10_000_000
    # the pixels the consensus gets from the log are the file's (whatever it then decides)
    from rlpf.image_io import read_image

    (_, paired), = list(scans_with_images(log, "/scan", "/camera/image_raw"))
    assert np.array_equal(paired.image, read_image(png)) and np.array_equal(paired.image, img)
    assert got["detections"] == want["detections"]
    def untimed(cands):  # the consensus' own run time differs between two runs
        return [{**c, "camera": {k: v for k, v in c["camera"].items() if k != "time_ms"}}
                if "camera" in c else c for c in cands]

    assert untimed(got["candidates"]) == untimed(want["candidates"])
    assert main(["detect", str(log), "--image-topic", "/camera/image_raw"]) == 2
    assert "--camera" in capsys.readouterr().err


def test_bad_logs_are_typed_errors_naming_file_and_topic(tmp_path, capsys, scans):
    good = tmp_path / "good.mcap"
    write_log(good, scans[:1])
    cases = {"missing.bag": None, "noise.bag": b"\x00junk" * 50, "noise.mcap": b"#" * 300,
             "cut.mcap": good.read_bytes()[:200], "empty.mcap": b""}
    for name, data in cases.items():
        p = tmp_path / name
        if data is not None:
            p.write_bytes(data)
        with pytest.raises(RosLogError, match=name):
            list(scans_with_images(p, "/scan"))
        assert main(["detect", str(p)]) == 2
        err = capsys.readouterr().err
        assert name in err and "Traceback" not in err
    with pytest.raises(RosLogError, match=r"/laser.*not in this log.*/scan \(sensor_msgs"):
        list(scans_with_images(good, "/laser"))
    with LogWriter(tmp_path / "typed.mcap") as w:
        s = scans[0]
        w.write("/scan", POSE_TYPE, scan_ns(s), __import__("sim.io.rosbag", fromlist=["x"])
                .pose_msg(w.store, scan_ns(s), "laser", 1.0, 0.0, 0.0, np.eye(3)))
    with pytest.raises(RosLogError, match="PoseWithCovarianceStamped, expected"):
        list(scans_with_images(tmp_path / "typed.mcap", "/scan"))
    assert main(["detect", str(good), "--topic", "/nope"]) == 2
    err = capsys.readouterr().err
    assert "good.mcap" in err and "/nope" in err
    # a scan message that breaks the LaserScan rules names file, topic and message
    bad = LaserScan(SPEC.angle_min, SPEC.angle_increment, SPEC.range_min, SPEC.range_max,
                    np.full(SPEC.num_beams, 2.0))
    with LogWriter(tmp_path / "neg.bag") as w:
        m = scan_to_msg(bad, w.store)
        m.ranges[3] = -1.0
        w.write("/scan", SCAN_TYPE, 1, m)
    assert main(["detect", str(tmp_path / "neg.bag")]) == 2
    err = capsys.readouterr().err
    assert "neg.bag /scan message 1" in err and "ranges[3]" in err
