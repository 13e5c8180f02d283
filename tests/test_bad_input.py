"""The README's promises on bad input, one test each: typed errors naming file, line, field,
value and rule; limits on what is read; streams that fail cleanly; no output overwritten."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from models.errors import (
    InvalidImageError,
    InvalidScanError,
    ModelError,
    OutputError,
    OutputExistsError,
    RlpfDockError,
)
from models.files import write_atomic
from models.scanner import load_scanner
from rlpf.image_io import MAX_IMAGE_PIXELS, read_image
from rlpf.laserscan import read_scan, read_scans
from sim.bench.fuzz import _png, _png_bomb

ROOT = Path(__file__).resolve().parents[1]
GOOD = {"angle_min": -1.0, "angle_increment": 0.01, "range_min": 0.1, "range_max": 30.0,
        "ranges": [1.0, None, 2.0]}


def scanner_yaml(tmp_path, text: str) -> str:
    src = (ROOT / "models/data/scanners/sick-s300.yaml").read_text()
    f = tmp_path / "mine.yaml"
    f.write_text(src.replace("  range_sigma: 0.012", text))
    return str(f)


def test_a_bad_value_names_file_line_field_value_and_rule(tmp_path):
    f = scanner_yaml(tmp_path, "  range_sigma: -0.01")
    with pytest.raises(ModelError) as e:
        load_scanner(f)
    err = e.value
    line = next(i for i, t in enumerate(Path(f).read_text().splitlines(), 1) if "-0.01" in t)
    assert (err.file, err.line, err.field, err.value) == (f, line, "noise.range_sigma", -0.01)
    assert ">= 0" in err.rule and f"{f}:{line}: noise.range_sigma = -0.01" in str(err)


@pytest.mark.parametrize("text,rule", [
    ("  range_sigma: .nan", "finite"), ("  range_sigma: .inf", "finite"),
    ("  range_sigma: 'a'", "number"), ("  range_sigma: 1.0e+999", "finite"),
    ("  range_sigma: 0.01\n  typo_sigma: 1", "unknown field"),
    ("  range_sigma: 0.01\n  range_sigma: 0.02", "duplicate key"),
])
def test_yaml_values_that_are_not_numbers_are_rejected(tmp_path, text, rule):
    with pytest.raises(ModelError, match=rule):
        load_scanner(scanner_yaml(tmp_path, text))


@pytest.mark.parametrize("text,rule", [
    ("name: &a [*a]\n", "recursive"),
    ("name: " + "[" * 500 + "]" * 500 + "\n", "nested deeper"),
    ("a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n"
        for p, c in zip("abcdefg", "bcdefgh", strict=True)), "nodes"),
    ("name: !!python/object/apply:os.system [echo hi]\n", "YAML"),
])
def test_yaml_attacks_are_rejected_cleanly(tmp_path, text, rule):
    f = tmp_path / "attack.yaml"
    f.write_text(text)
    with pytest.raises(ModelError, match=rule):
        load_scanner(str(f))


def test_scan_file_errors_name_the_field_and_non_finite_numbers_are_rejected(tmp_path):
    f = tmp_path / "s.json"
    for over, field in [({"range_max": 1e999}, "range_max"), ({"stamp": float("nan")}, "stamp"),
                        ({"ranges": [1.0, float("inf")]}, "ranges[1]"),
                        ({"scan_time": -1.0}, "scan_time"), ({"frame_id": 3}, "frame_id"),
                        ({"angle_incr": 0.01}, "angle_incr")]:
        f.write_text(json.dumps({**GOOD, **over}).replace("Infinity", "1e999"))
        with pytest.raises(InvalidScanError) as e:
            read_scan(f)
        assert e.value.field == field and str(f) in str(e.value)


def test_jsonl_errors_name_file_and_line_and_bad_lines_can_be_skipped(tmp_path):
    f = tmp_path / "s.jsonl"
    good = json.dumps(GOOD)
    f.write_text("\n".join([good, good, json.dumps({**GOOD, "range_min": -1}), good, "{"]))
    with pytest.raises(InvalidScanError) as e:
        list(read_scans(f))
    assert e.value.line == 3 and f"{f}:3: range_min" in str(e.value)
    bad: list = []
    assert len(list(read_scans(f, skip_bad=True, bad=bad))) == 3
    assert [b.line if b.line else str(b).split(":")[1] for b in bad] == [3, "5"]


def test_endless_inputs_fail_at_the_size_limit(tmp_path):
    zero = tmp_path / "zero.jsonl"
    zero.symlink_to("/dev/zero")
    with pytest.raises(InvalidScanError, match="longer than the limit"):
        list(read_scans(zero))
    with pytest.raises(InvalidScanError, match="larger than the limit"):
        read_scan("/dev/zero")
    with pytest.raises(InvalidImageError, match="larger than the limit"):
        read_image("/dev/zero")


def test_images_are_checked_before_decoding(tmp_path):
    f = tmp_path / "i.png"
    f.write_bytes(_png(64, 48, 1))
    assert read_image(f).shape == (48, 64, 3)
    f.write_bytes(_png_bomb(30000, 30000))  # 2.7 GB decoded, 10 kB on disk
    with pytest.raises(InvalidImageError, match=f"{MAX_IMAGE_PIXELS / 1e6:g} Mpx"):
        read_image(f)
    f.write_bytes(_png(64, 48)[:100])
    with pytest.raises(InvalidImageError, match="not a readable image"):
        read_image(f)


def test_outputs_are_never_overwritten_or_left_half_written(tmp_path, monkeypatch):
    out = tmp_path / "x.json"
    out.write_text("keep")
    with pytest.raises(OutputExistsError):
        write_atomic(out, "new")
    with pytest.raises(OutputError, match="does not exist"):
        write_atomic(tmp_path / "no" / "x.json", "new")
    with pytest.raises(OutputError, match="directory"):
        write_atomic(tmp_path, "new")

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OutputError, match="No space left"):
        write_atomic(out, "new", force=True)
    assert out.read_text() == "keep" and sorted(p.name for p in tmp_path.iterdir()) == [
        "x.json"]


def rlpf_dock(*args: str, stdout=subprocess.PIPE, shell: str | None = None):
    exe = str(Path(sys.executable).with_name("rlpf-dock"))
    cmd = shell.replace("rlpf-dock", exe) if shell else [exe, *args]
    return subprocess.run(cmd, shell=shell is not None, executable="/bin/bash" if shell else None,
                          stdout=stdout, stderr=subprocess.PIPE, text=True, timeout=120, cwd=ROOT)


def test_cli_streams_and_no_arguments():
    r = rlpf_dock()
    assert r.returncode == 2 and "usage: rlpf-dock" in r.stderr and "command" in r.stderr
    r = rlpf_dock(shell="set -o pipefail; rlpf-dock scenario show two-pallets | head -1")
    assert r.stdout == "{\n" and "Traceback" not in r.stderr and r.returncode in (0, 141)
    with open("/dev/full", "w") as full:
        r = rlpf_dock("scenario", "show", "two-pallets", stdout=full)
    assert r.returncode == 2 and "No space left" in r.stderr and "Traceback" not in r.stderr


def test_cli_bench_refuses_to_overwrite_its_outputs(tmp_path):
    from sim.cli import main

    out = tmp_path / "x.json"
    out.write_text("mine")
    assert main(["bench", "docking", "--quick", "--out", str(out)]) == 2
    out.unlink()
    partial = tmp_path / "x.json.partial.jsonl"
    partial.write_text("mine")
    assert main(["bench", "docking", "--quick", "--out", str(out)]) == 2
    assert partial.read_text() == "mine" and not out.exists()


def test_cli_plan_refuses_a_profile_whose_sidecar_is_itself(tmp_path, capsys):
    """``plan --out x.json``: the sidecar (the name with .json) was the CSV itself and
    overwrote it silently; two outputs of one command that are one file are refused, with
    --force too, before the solve, and nothing is written."""
    from sim.cli import main

    out = tmp_path / "x.json"
    for extra in ([], ["--force"]):
        assert main(["plan", "--pallet", "5,-0.5,0.1", "--out", str(out), *extra]) == 2
        assert "would be the same file" in capsys.readouterr().err
        assert not out.exists()
    png = tmp_path / "p.csv"
    assert main(["plan", "--pallet", "5,-0.5,0.1", "--out", str(png), "--png", str(png)]) == 2
    assert not png.exists()


def test_every_error_is_an_rlpf_dock_error():
    for cls in (InvalidImageError, InvalidScanError, ModelError, OutputError,
                OutputExistsError):
        assert issubclass(cls, RlpfDockError)
    assert np.isfinite(MAX_IMAGE_PIXELS)


def test_a_device_output_is_written_in_place_never_replaced():
    import stat

    write_atomic("/dev/null", "x", force=True)
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


def test_cli_seeds_and_empty_outputs_are_argument_errors(tmp_path, capsys):
    from sim.cli import main

    assert main(["scan", "--seed", "-1", "--out", str(tmp_path / "s.json")]) == 2
    assert "seed must be an integer" in capsys.readouterr().err
    assert main(["scenario", "show", "single-pallet", "--out", ""]) == 2
    assert "not a file name" in capsys.readouterr().err
