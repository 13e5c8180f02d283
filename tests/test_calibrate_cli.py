"""``rlpf-dock calibrate`` on simulated captures written to files in the documented layout
(sim.io.captures): X_LC recovered within 5 mm / 0.2 deg from a camera bumped 2.7 cm / 2.7 deg
off its file's mounting; the camera file it writes is read by load_camera (detect --camera);
the covariance's 1-sigma agrees with rlpf.calibration's; bad capture folders are typed
errors."""

import json
import shutil

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from models.camera import load_camera
from rlpf.calibration import calibrate_captures
from sim.calibration_captures import DEFAULT_BOARD, make_captures
from sim.cli import main
from sim.io.captures import find_captures, load_capture, parse_board, write_captures

CAM = load_camera("default-640x480")
X_TRUE = CAM.X_LC() @ RigidTransform(RollPitchYaw(np.radians([1.0, -1.5, 2.0])),
                                     [0.015, -0.02, 0.01])
BOARD = "11x8x0.05"  # DEFAULT_BOARD: 12 x 9 squares of 5 cm


def errors(X, Y) -> tuple[float, float]:
    R = X.rotation().inverse().multiply(Y.rotation()).matrix()
    return (float(np.linalg.norm(X.translation() - Y.translation())),
            float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))))


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    d = tmp_path_factory.mktemp("captures")
    caps = make_captures(8, 3, CAM, "s300", X_TRUE, scans_per_capture=20)
    names = write_captures(caps, d / "scans", d / "images")
    assert names[0] == "pose_01" and (d / "images" / "pose_01.png").is_file()
    return d


def test_calibrate_recovers_the_mounting_from_capture_files(folders, capsys):
    d = folders
    out = d / "camera.yaml"
    assert parse_board(BOARD) == DEFAULT_BOARD
    assert main(["calibrate", "--scans", str(d / "scans"), "--images", str(d / "images"),
                 "--board", BOARD, "--out", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert len(rep["used"]) == 8 and not rep["rejected"]
    assert rep["rms_residual_m"] < 0.015  # the S300's 12 mm range noise
    assert [c["name"] for c in rep["per_capture"]] == [f"pose_{k:02d}" for k in range(1, 9)]
    assert all(0.005 < c["range_rms_m"] < 0.02 and c["reprojection_px"] < 1.0
               for c in rep["per_capture"])
    cam = load_camera(str(out))  # what detect --camera reads
    dt, dr = errors(cam.X_LC(), X_TRUE)
    assert dt < 0.005 and dr < 0.2
    d0, r0 = errors(CAM.X_LC(), X_TRUE)  # from a guess far from the truth
    assert d0 > 0.02 and r0 > 2.0
    assert (cam.fx, cam.distortion, cam.width) == (CAM.fx, CAM.distortion, CAM.width)
    # the reported covariance: symmetric, positive definite, its translation 1-sigma that of
    # the library's, computed in another parametrization from scipy's Jacobian, which is
    # weighted by the soft-L1 loss (~0.85 at the laser's 12 mm noise: 10-20 % larger sigmas)
    cov = np.array(rep["covariance"])
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)
    files = find_captures(d / "scans", d / "images")
    loaded = [load_capture(c, CAM) for c in files]
    lib = calibrate_captures([i for i, _ in loaded], [p for _, p in loaded], CAM,
                             DEFAULT_BOARD, CAM.X_LC())
    ratio = np.sqrt(np.diag(cov))[:3] / lib.sd_translation_m
    assert np.all((ratio > 0.75) & (ratio < 1.0)), ratio
    assert np.allclose(rep["X_LC"]["xyz"], lib.X_LC.translation(), atol=1e-9)


def test_bad_capture_folders_are_typed_errors(folders, tmp_path, capsys):
    d = folders
    scans, images = tmp_path / "scans", tmp_path / "images"
    shutil.copytree(d / "scans", scans)
    shutil.copytree(d / "images", images)
    base = ["calibrate", "--scans", str(scans), "--images", str(images), "--board", BOARD,
            "--out", str(tmp_path / "c.yaml")]

    def fails(argv, *words):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert all(w in err for w in words) and "Traceback" not in err, err

    fails(base[:6] + ["9x6", "--out", str(tmp_path / "c.yaml")], "COLSxROWSxSQUARE")
    (images / "pose_03.png").rename(tmp_path / "moved.png")
    fails(base, "pose_03.jsonl", "no image")
    for p in [*scans.iterdir(), *images.iterdir()]:
        if p.stem not in ("pose_01", "pose_02"):
            p.unlink()
    fails(base, "at least 3")
    (images / "pose_01.png").write_bytes(b"not a png")
    fails(base, "pose_01.png")
    fails(base[:2] + [str(tmp_path / "none")] + base[3:], "not a directory")
    (tmp_path / "c.yaml").write_text("x")
    fails(base, "exists")
