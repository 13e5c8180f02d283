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
    # every detection the perception made (those the filter used among them)
    dets = messages(log, "/rlpf/detections")
    assert len(dets) >= summary["detections_used"]
    assert all(m.header.frame_id == "odom" for _, m in dets)
    # the recorded scans through detect: one line per scan, with the scan's stamp
    assert main(["detect", str(log), "--topic", "/scan"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [x["stamp_ns"] for x in lines] == [t for t, _ in scans]
    # never over an existing log
    assert main(["simulate", "--no-meshcat", "--config-text", SHORT, "--bag",
                 str(log)]) == 2
    assert "exists" in capsys.readouterr().err
