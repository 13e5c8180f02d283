"""Setpoints as CAN frames (sim.io.can, the shipped DBC): the DBC's message and signals, the
round trip export --format can -> .asc / .blf / .log -> decode with the DBC = the profile
(to the DBC's resolution), the same bytes twice, and a simulated run streamed on a
python-can virtual bus with its frame rate measured at the receiver."""

import threading
import time

import numpy as np
import pytest

from sim.cli import main
from sim.closed_loop.controller import CONTROL_RATE_HZ, PHASES
from sim.closed_loop.export import read_run
from sim.io.can import (
    DEFAULT_DBC,
    SIGNALS,
    CanLogError,
    crc8_sae_j1850,
    decode_frames,
    load_codec,
    profile_frames,
    read_can_log,
)

SHORT = "controller: {timeout: 2.0}"  # 2 s of a run: 100 controller ticks


def test_the_dbc_describes_the_setpoint_frame():
    assert crc8_sae_j1850(b"123456789") == 0x4B  # the CRC's check value
    codec = load_codec()
    m = codec.message
    assert m.length == 8 and codec.cycle_time_s == pytest.approx(1 / CONTROL_RATE_HZ)
    assert [s.name for s in m.signals] == list(SIGNALS)
    units = {s.name: s.unit for s in m.signals}
    assert units["SteerAngle"] == "rad" and units["SteerRate"] == "rad/s"
    assert units["Speed"] == "m/s"
    assert dict(m.get_signal_by_name("Phase").choices) == {i: str(p)
                                                           for i, p in enumerate(PHASES)}
    # saturation at the signal's range, counted; a flipped bit fails the checksum
    data = codec.encode(10.0, 0.0, -0.5, 1, 3)
    vals = codec.decode(data)
    assert vals["SteerAngle"] == pytest.approx(3.2767) and codec.saturated == 1
    assert vals["Speed"] == pytest.approx(-0.5) and vals["RollingCounter"] == 3
    bad = bytearray(data)
    bad[2] ^= 0x01
    with pytest.raises(CanLogError, match="checksum"):
        codec.decode(bytes(bad))


@pytest.fixture(scope="module")
def streamed(tmp_path_factory):
    """A short simulated run exported as CSV while its setpoints are streamed on a virtual
    bus; the receiver stamps each frame's arrival on the wall clock."""
    import can

    d = tmp_path_factory.mktemp("can")
    rx = can.Bus(interface="virtual", channel="rlpf-test")
    got, stop = [], threading.Event()

    def receive():
        while not stop.is_set():
            m = rx.recv(timeout=0.05)
            if m is not None:
                got.append((time.perf_counter(), m))

    th = threading.Thread(target=receive, daemon=True)
    th.start()
    code = main(["simulate", "--no-meshcat", "--config-text", SHORT, "--can",
                 "virtual:rlpf-test", "--export", str(d / "run.csv")])
    time.sleep(0.2)
    stop.set()
    th.join()
    rx.shutdown()
    assert code in (0, 1)
    return d, got


def test_virtual_bus_streams_the_setpoints_at_the_controller_rate(streamed, capsys):
    d, got = streamed
    cols, _ = read_run(d / "run.csv")
    codec = load_codec()
    dec = decode_frames([m for _, m in got], codec)
    n = len(cols["t"])
    assert len(dec.t) >= n - 1 and dec.counter_errors == 0 and dec.other_frames == 0
    k = min(len(dec.t), n)
    # stamps: the controller's ticks (50 Hz); values: the run's setpoints to the DBC's LSB
    assert np.allclose(np.diff(dec.t), 1 / CONTROL_RATE_HZ, atol=1e-9)
    assert np.allclose(dec.t[:k], cols["t"][:k], atol=1e-9)
    for sig, col, lsb in (("SteerAngle", "delta", 1e-4), ("SteerRate", "v_delta", 1e-4),
                          ("Speed", "u", 1e-3)):
        assert np.max(np.abs(dec.signals[sig][:k] - cols[col][:k])) <= lsb / 2 + 1e-12
    assert np.array_equal(dec.signals["Phase"][:k], cols["phase"][:k])
    # measured at the receiver (its thread's arrival times, with their own jitter): paced
    # at the controller's rate, not faster (unpaced, the frames of the simulated ticks
    # between two solves arrive in bursts: ~86 Hz median on this machine)
    gaps = np.diff([w for w, _ in got])
    rate = 1.0 / np.median(gaps)
    print(f"virtual bus: {len(got)} frames, measured median rate {rate:.1f} Hz "
          f"(p10 {1 / np.percentile(gaps, 90):.1f} Hz, p90 {1 / np.percentile(gaps, 10):.1f} "
          "Hz)")
    assert rate <= 1.05 * CONTROL_RATE_HZ  # the lower side depends on the machine: printed


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log"])
def test_export_can_round_trip(streamed, tmp_path, capsys, suffix):
    d, _ = streamed
    out = tmp_path / f"steer{suffix}"
    assert main(["export", "--run", str(d / "run.csv"), "--format", "can", "--out",
                 str(out)]) in (0, 1)
    assert "frames of DockSetpoints" in capsys.readouterr().out
    cols, _ = read_run(d / "run.csv")
    codec = load_codec()
    dec = read_can_log(out, codec)
    assert len(dec.t) == len(cols["t"]) and dec.counter_errors == 0
    assert np.allclose(dec.t, cols["t"], atol=1e-6)  # the formats' time resolution
    assert np.max(np.abs(dec.signals["SteerAngle"] - cols["delta"])) <= 0.5e-4 + 1e-12
    assert np.max(np.abs(dec.signals["Speed"] - cols["u"])) <= 0.5e-3 + 1e-12
    assert np.array_equal(dec.signals["Phase"], cols["phase"])
    assert np.array_equal(dec.signals["RollingCounter"], np.arange(len(cols["t"])) % 16)
    # same profile, same bytes; never over an existing file without --force
    again = tmp_path / f"again{suffix}"
    main(["export", "--run", str(d / "run.csv"), "--format", "can", "--out", str(again)])
    assert again.read_bytes() == out.read_bytes()
    assert main(["export", "--run", str(d / "run.csv"), "--format", "can", "--out",
                 str(out)]) == 2
    assert "exists" in capsys.readouterr().err


def test_bad_dbc_and_can_outputs_are_typed_errors(streamed, tmp_path, capsys):
    d, _ = streamed
    run = str(d / "run.csv")
    text = DEFAULT_DBC.read_text()
    cases = {"nosig.dbc": (text.replace(" SG_ Checksum : 56|8@1+ (1,0) [0|255] \"\" "
                                        "TRUCK_ECU\n", ""), "Checksum"),
             "junk.dbc": ("BO_ oops\n\x00\x01", "not a readable DBC"),
             "nomsg.dbc": (text.replace("DockSetpoints", "Other"), "DockSetpoints")}
    for name, (body, what) in cases.items():
        f = tmp_path / name
        f.write_text(body)
        assert main(["export", "--run", run, "--format", "can", "--dbc", str(f), "--out",
                     str(tmp_path / "x.asc")]) == 2
        err = capsys.readouterr().err
        assert name in err and what in err and "Traceback" not in err
    assert main(["export", "--run", run, "--format", "can", "--out",
                 str(tmp_path / "x.txt")]) == 2
    assert ".asc, .blf or .log" in capsys.readouterr().err
    assert main(["export", "--run", run, "--dbc", str(DEFAULT_DBC), "--out",
                 str(tmp_path / "x.csv")]) == 2
    nan = {"t": np.array([0.0, 0.02]), "delta": np.array([0.0, np.nan]),
           "v_delta": np.zeros(2), "u": np.zeros(2), "phase": np.zeros(2, int)}
    with pytest.raises(CanLogError, match="row 2: delta"):
        profile_frames(load_codec(), nan)
    corrupt = tmp_path / "c.blf"
    corrupt.write_bytes(b"LOGG" + b"\xff" * 40)
    with pytest.raises(CanLogError, match="c.blf"):
        read_can_log(corrupt, load_codec())
