"""``simulate --bag``: a simulated run recorded as an MCAP file (sim.io.taps) holds the scans,
odometry, tf, plans, detections and setpoints of the run, stamped in simulated time, and its
scans feed ``detect`` like any log."""

import json

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from sim.cli import main
from sim.closed_loop.export import read_run

SHORT = "controller: {timeout: 2.0}"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("bag")
    code = main(["simulate", "--no-meshcat", "--config-text", SHORT, "--bag",
                 str(d / "run.mcap"), "--export", str(d / "run.csv")])
    assert code in (0, 1)
    return d


def messages(path, topic):
    with AnyReader([path]) as r:
        conns = [c for c in r.connections if c.topic == topic]
        if not conns:  # (no connections would read every topic)
            return []
        return [(t, r.deserialize(raw, c.msgtype)) for c, t, raw in r.messages(conns)]


def test_the_log_holds_the_run(recorded, capsys):
    d = recorded
    log = d / "run.mcap"
    with AnyReader([log]) as r:
        topics = {c.topic: c.msgtype for c in r.connections}
    want = {"/scan": "sensor_msgs/msg/LaserScan", "/odom": "nav_msgs/msg/Odometry",
            "/tf": "tf2_msgs/msg/TFMessage", "/tf_static": "tf2_msgs/msg/TFMessage",
            "/rlpf/setpoints": "rlpf_dock_msgs/msg/Setpoints",
            "/rlpf/plan": "nav_msgs/msg/Path",
            "/rlpf/detections": "geometry_msgs/msg/PoseWithCovarianceStamped"}
    assert {k: v for k, v in topics.items() if k != "/rlpf/detections"} == {
        k: v for k, v in want.items() if k != "/rlpf/detections"}
    assert topics.get("/rlpf/detections", want["/rlpf/detections"]) == want["/rlpf/detections"]
    cols, meta = read_run(d / "run.csv")
    sp = messages(log, "/rlpf/setpoints")
    # one setpoint message per controller tick, the exported run's values, stamped in sim time
    k = min(len(sp), len(cols["t"]))
    assert k >= len(cols["t"]) - 1
    assert np.allclose([t * 1e-9 for t, _ in sp[:k]], cols["t"][:k], atol=1e-9)
    assert np.array_equal([m.steer_angle for _, m in sp[:k]], cols["delta"][:k])
    assert np.array_equal([m.speed for _, m in sp[:k]], cols["u"][:k])
    assert all(m.phase_name == meta["codes"]["phase"][str(m.phase)] for _, m in sp)
    odom = messages(log, "/odom")
    assert np.allclose([m.pose.pose.position.x for _, m in odom[:k]], cols["x"][:k])
    summary = meta["outcome"]
    scans = messages(log, "/scan")
    assert len(scans) == summary["scans"]
    assert all(m.header.frame_id == "laser" for _, m in scans)
    plans = messages(log, "/rlpf/plan")
    assert len(plans) >= 1 and all(len(m.poses) == 60 for _, m in plans)
    # every detection the perception made (those the filter used among them, but for the
    # camera-band candidates a confirmed track took: they are not detections)
    dets = messages(log, "/rlpf/detections")
    assert len(dets) >= summary["detections_used"] - summary["detections_track_confirmed"]
    assert all(m.header.frame_id == "odom" for _, m in dets)
    # the recorded scans through detect: one line per scan, with the scan's stamp
    assert main(["detect", str(log), "--topic", "/scan"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [x["stamp_ns"] for x in lines] == [t for t, _ in scans]
    # never over an existing log
    assert main(["simulate", "--no-meshcat", "--config-text", SHORT, "--bag",
                 str(log)]) == 2
    assert "exists" in capsys.readouterr().err


class FakeTap:
    """The inputs a TapSystem would hand its sinks at one tick."""

    def __init__(self, **values):
        self.values = values

    def value(self, name, context):
        return self.values.get(name)


def test_recorder_writes_images_and_a_ros1_log_without_tf(tmp_path):
    """The recorder's camera images (rgb8, paired back with the scans by stamp) and its ROS 1
    output (no tf2_msgs in ROS 1's typestore: no /tf), without a simulation."""
    from models.frames import Pose2
    from models.scanner import load_scanner
    from rlpf.laserscan import LaserScan
    from sim.closed_loop.controller import ControllerState
    from sim.closed_loop.perception import PerceptionOutput
    from sim.io.rosbag import LogWriter, scans_with_images
    from sim.io.taps import BagRecorder

    spec = load_scanner("s300")
    img = np.arange(48 * 64 * 3, dtype=np.uint32).astype(np.uint8).reshape(48, 64, 3)
    for name in ("r.bag", "r.mcap"):
        with LogWriter(tmp_path / name) as w:
            rec = BagRecorder(w, Pose2(1.0, 0.0, 0.0))
            for k in range(3):
                t = 0.08 * k
                scan = LaserScan.from_spec(spec, np.full(spec.num_beams, 3.0), stamp=t,
                                           meta={"valid": True, "ids": np.zeros(1)})
                tap = FakeTap(scan=scan, image={"image": img, "stamp": t},
                              detections=PerceptionOutput(),
                              estimated_state=np.zeros(11),
                              setpoints=np.array([0.1, 0.0, 0.3, 0.0, 0.0]),
                              status=ControllerState())
                rec.tick(t, tap, None)
        assert rec.counts["scans"] == 3 and rec.counts["images"] == 3
        with AnyReader([tmp_path / name]) as r:
            topics = {c.topic for c in r.connections}
        assert ("/tf" in topics) == (name == "r.mcap") and "/odom" in topics
        pairs = list(scans_with_images(tmp_path / name, "/scan", "/camera/image_raw"))
        assert len(pairs) == 3 and all(np.array_equal(im.image, img) for _, im in pairs)
