"""The camera consensus as a pipeline of gates: every gate decides with its typed cause
(ConsensusReason) and the text of the verdict, the statuses serialize to the same strings as
before (ConsensusStatus is str-valued), and consensus() is the first rejection of GATES."""

import json

import numpy as np
import pytest

from models.camera import load_camera
from models.frames import Pose2
from models.pallet import load_pallet
from models.scanner import load_scanner
from rlpf import camera_consensus as cc
from rlpf.camera_consensus import ConsensusReason as R
from rlpf.laserscan import LaserScan
from sim.camera import CameraRenderer
from sim.world import PalletInstance, Scene, box

H = 0.06  # m, laser height
CAM = load_camera("default-640x480")
MODEL = load_pallet("epal-800")
X_LP = Pose2(3.2, 0.15, np.radians(6.0))


@pytest.fixture(scope="module")
def case():
    """A pallet at X_LP before a wall: (image, scan points in L)."""
    sc = Scene("p", [PalletInstance("epal-800", X_LP)],
               [box("wall", 6.5, 0.0, 0.0, 0.2, 14.0, 2.5, color=(0.8, 0.8, 0.76))], seed=3)
    spec = load_scanner("s300")
    r, _ = sc.scan(spec, np.random.default_rng(0))
    pts, _ = LaserScan.from_spec(spec, r).points()
    return CameraRenderer(CAM, shadows=False).render(sc), pts


def moved(dx=0.0, dy=0.0, dyaw_deg=0.0, X=X_LP) -> Pose2:
    return Pose2(X.x + dx, X.y + dy, X.yaw + np.radians(dyaw_deg))


def test_statuses_serialize_to_the_strings_of_the_json_outputs():
    assert cc.ACCEPT is cc.ConsensusStatus.ACCEPT and cc.REJECT is cc.ConsensusStatus.REJECT
    assert (cc.ACCEPT, cc.REJECT) == ("accepted", "rejected")
    d = cc.ConsensusResult(cc.REJECT, "no camera calibration").to_dict()
    assert type(d["verdict"]) is str and d["verdict"] == "rejected"
    assert json.dumps(d).startswith('{"verdict": "rejected", "reason": "no camera calibration"')
    assert cc.ConsensusResult("accepted", "").accepted  # plain strings still work


@pytest.mark.parametrize("pose, cause, text", [
    (X_LP, R.CONFIRMED, "camera confirms: D_chamfer"),
    (moved(dyaw_deg=4.0), R.YAW_DOUBTFUL, "the image fits the pallet turned by -3.0 deg"),
    (moved(dy=0.05), R.OFF_GATE, "px from the laser pose (gate 6.0 px)"),
    (moved(dy=0.20), R.NO_MATCH, "image edges do not match the pallet template"),
    (Pose2(-3.2, 0.15, 0.0), R.NOT_PROJECTABLE, "(behind the camera"),
    (Pose2(3.2, 3.0, 0.0), R.OUTSIDE_IMAGE, "% inside the camera image"),
    (Pose2(40.0, 0.0, 0.0), R.TOO_SMALL, "pallet too small in the image"),
])
def test_each_gate_decides_with_its_typed_cause(case, pose, cause, text):
    img, pts = case
    res = cc.consensus(img, CAM, MODEL, pose, H, pts)
    assert res.cause is cause and text in res.reason
    assert res.accepted == (cause is R.CONFIRMED)
    assert "cause" not in res.to_dict()  # the JSON outputs keep their fields


@pytest.mark.parametrize("make, cause", [
    (lambda im: None, R.NO_IMAGE),
    (lambda im: np.zeros_like(im), R.BLACK_IMAGE),
    (lambda im: np.full_like(im, 255), R.SATURATED_IMAGE),
    (lambda im: im.astype(np.float32), R.INVALID_IMAGE),
    (lambda im: im[::2, ::2], R.INVALID_IMAGE),
    (lambda im: np.full_like(im, 100), R.NO_CONTRAST),
])
def test_bad_images_have_typed_causes(case, make, cause):
    img, pts = case
    bad = make(img)
    prep = cc.prepare_image(bad, CAM, pts)
    _, why = cc.check_image(bad, CAM, cc.ConsensusConfig())
    assert prep.why == why
    assert (prep.cause is None) == (cause is R.NO_CONTRAST)  # a flat image is a usable one
    for image in (bad, prep):
        res = cc.consensus(image, CAM, MODEL, X_LP, H, pts)
        assert res.cause is cause and not res.accepted
        assert res.reason == (why or res.reason)


def test_nearer_object_in_front_of_the_pallet_is_occlusion(case):
    img, _ = case
    # a wall of laser points 1.5 m away across the line of sight, in beam order (CCW)
    pts = np.stack([np.full(80, 1.5), np.linspace(-0.6, 0.9, 80)], axis=1)
    res = cc.consensus(img, CAM, MODEL, X_LP, H, pts)
    assert res.cause is R.OCCLUDED and "behind nearer objects" in res.reason
    assert cc.consensus(img, CAM, MODEL, X_LP, H, None).cause is R.CONFIRMED


@pytest.mark.parametrize("cfg, cause", [
    (cc.ConsensusConfig(max_edge_fraction=0.01), R.TOO_MANY_EDGES),
    (cc.ConsensusConfig(max_bridge_contrast=-1.0), R.NOT_ONE_FACE),
    (cc.ConsensusConfig(max_chamfer_px=0.5), R.NO_MATCH),
    (cc.ConsensusConfig(gate_px=-1.0), R.OFF_GATE),
])
def test_thresholds_reach_their_gate(case, cfg, cause):
    img, pts = case
    res = cc.consensus(img, CAM, MODEL, X_LP, H, pts, cfg)
    assert res.cause is cause and not res.accepted
    assert np.isfinite(res.d_chamfer)  # rejected after the match: its figures are reported


@pytest.mark.parametrize("pose", [X_LP, moved(dy=0.20), moved(dyaw_deg=4.0),
                                  Pose2(40.0, 0.0, 0.0)])
def test_consensus_is_the_first_rejection_of_the_gates(case, pose):
    img, pts = case
    cfg = cc.ConsensusConfig()
    prep = cc.prepare_image(img, CAM, pts, cfg)
    res = cc.consensus(prep, CAM, MODEL, pose, H, pts, cfg)
    ctx = cc.CandidateContext(CAM, MODEL, pose, H, cfg, prep, False,
                              cc.ConsensusResult(cc.REJECT, "", lrf=prep.lrf,
                                                 points=prep.points))
    ran = []
    for gate in cc.GATES:
        ran.append(gate.__name__)
        rejection = gate(ctx)
        if rejection is not None:
            assert (rejection.cause, rejection.reason) == (res.cause, res.reason)
            break
    else:
        assert res.accepted and ran[-1] == "gate_yaw"
    d0, d1 = res.to_dict(), ctx.res.to_dict()
    d0.pop("time_ms"), d1.pop("time_ms")
    if not res.accepted:
        d1["reason"] = res.reason
    else:
        d1["verdict"], d1["reason"] = d0["verdict"], d0["reason"]
    assert d0 == d1
