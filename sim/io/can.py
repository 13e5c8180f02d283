"""Setpoints as CAN frames: a DBC (``cantools``) and python-can's log writers and buses.

The shipped DBC, ``models/data/rlpf_dock_setpoints.dbc``, has one message, ``DockSetpoints``
(ID 0x210, 8 bytes, cycle 20 ms = the controller's 50 Hz): ``SteerAngle`` (rad, 1e-4),
``SteerRate`` (rad/s, 1e-4), ``Speed`` (m/s, 1e-3), ``Phase`` (the controller's Phase, named in
the DBC's value table), ``RollingCounter`` (+1 per frame, modulo 16) and ``Checksum``
(CRC-8/SAE-J1850 of the 8 bytes with the checksum field 0). A user's DBC may place and scale
the signals differently but must have that message and those signals (DbcError otherwise).
A value outside a signal's range is saturated to it (and counted).

:func:`write_can_log` writes frames to ``.asc`` / ``.blf`` / ``.log`` (candump) through
python-can's writers, timestamps = the profile's time base (s; the ASC header dates are the
same UTC epoch, so the same profile gives the same bytes); :func:`read_can_log` reads and
decodes them back, checking counter and checksum. :class:`CanStreamer` sends frames on a
python-can bus (``virtual`` for tests) paced to the wall clock, never ahead of the frames'
stamps.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

import models
from models.errors import OutputError, RlpfDockError

DEFAULT_DBC = Path(models.__file__).resolve().parent / "data" / "rlpf_dock_setpoints.dbc"
MESSAGE = "DockSetpoints"
SIGNALS = ("SteerAngle", "SteerRate", "Speed", "Phase", "RollingCounter", "Checksum")
LOG_SUFFIXES = (".asc", ".blf", ".log")
COUNTER_MOD = 16


class DbcError(RlpfDockError, ValueError):
    """A DBC file that cannot be read or lacks the setpoint message or a signal."""


class CanLogError(RlpfDockError, ValueError):
    """A CAN log that cannot be read, or a frame that fails its checksum or counter."""


def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8/SAE-J1850: polynomial 0x1D, initial 0xFF, final XOR 0xFF (check("123456789") =
    0x4B)."""
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


@dataclass
class SetpointCodec:
    """The DockSetpoints message of a DBC: encode setpoints into frames, decode them back."""

    path: Path
    db: object
    message: object
    saturated: int = 0  # values saturated to their signal's range so far

    @property
    def frame_id(self) -> int:
        return int(self.message.frame_id)

    @property
    def cycle_time_s(self) -> float | None:
        ct = self.message.cycle_time
        return None if ct is None else ct / 1000.0

    def _clip(self, name: str, v: float) -> float:
        s = self.message.get_signal_by_name(name)
        lo = s.minimum if s.minimum is not None else -np.inf
        hi = s.maximum if s.maximum is not None else np.inf
        c = float(np.clip(v, lo, hi))
        if c != v:
            self.saturated += 1
        return c

    def encode(self, delta: float, v_delta: float, u: float, phase: int, counter: int) -> bytes:
        """The 8 data bytes of one frame (checksum filled in)."""
        vals = {"SteerAngle": self._clip("SteerAngle", delta),
                "SteerRate": self._clip("SteerRate", v_delta),
                "Speed": self._clip("Speed", u), "Phase": int(phase),
                "RollingCounter": int(counter) % COUNTER_MOD, "Checksum": 0}
        data = self.message.encode(vals, strict=False)
        vals["Checksum"] = crc8_sae_j1850(data)
        return bytes(self.message.encode(vals, strict=False))

    def decode(self, data: bytes, where: str = "frame") -> dict:
        """Signal values (scaled, units of the DBC) of one frame; CanLogError if its checksum
        is wrong."""
        try:
            vals = self.message.decode(bytes(data), decode_choices=False)
        except Exception as e:  # noqa: BLE001 - cantools raises several types on bad data
            raise CanLogError(f"{where}: not a {MESSAGE} frame: {e}") from e
        zero = dict(vals, Checksum=0)
        if crc8_sae_j1850(self.message.encode(zero, strict=False)) != vals["Checksum"]:
            raise CanLogError(f"{where}: checksum {vals['Checksum']:#04x} does not match the "
                              "data (CRC-8/SAE-J1850)")
        return vals


def load_codec(path=None) -> SetpointCodec:
    """The setpoint codec of a DBC file (default: the shipped one); DbcError naming the file
    and what is missing."""
    import cantools

    p = Path(path) if path is not None else DEFAULT_DBC
    if not p.is_file():
        raise DbcError(f"DBC file {p} not found")
    try:
        db = cantools.database.load_file(str(p), database_format="dbc")
    except Exception as e:  # noqa: BLE001 - cantools' parser raises many types
        raise DbcError(f"{p}: not a readable DBC file: {str(e)[:200]}") from e
    try:
        msg = db.get_message_by_name(MESSAGE)
    except KeyError:
        raise DbcError.at(p, "message", MESSAGE, "missing: the DBC must define the "
                          f"setpoint message with signals {', '.join(SIGNALS)}") from None
    names = {s.name for s in msg.signals}
    for s in SIGNALS:
        if s not in names:
            raise DbcError.at(p, f"{MESSAGE}.signal", s, "missing")
    for s in ("Phase", "RollingCounter", "Checksum"):
        sig = msg.get_signal_by_name(s)
        if sig.scale != 1 or sig.offset != 0 or sig.is_signed:
            raise DbcError.at(p, f"{MESSAGE}.{s}", sig.scale, "must be unsigned, scale 1, "
                              "offset 0")
    if msg.get_signal_by_name("Checksum").length != 8:
        raise DbcError.at(p, f"{MESSAGE}.Checksum", msg.get_signal_by_name("Checksum").length,
                          "must be 8 bits (CRC-8)")
    return SetpointCodec(p, db, msg)


def profile_frames(codec: SetpointCodec, cols: dict, channel=0) -> list:
    """One python-can Message per row of an executed run's columns (t, delta, v_delta, u,
    phase), timestamp = t (s)."""
    import can

    out = []
    for name in ("t", "delta", "v_delta", "u", "phase"):
        if name not in cols:
            raise CanLogError(f"the run has no '{name}' column")
        bad = np.flatnonzero(~np.isfinite(np.asarray(cols[name], dtype=float)))
        if bad.size:
            raise CanLogError(f"row {int(bad[0]) + 1}: {name} = {cols[name][bad[0]]}: a "
                              "setpoint must be a finite number to be sent")
    for k in range(len(cols["t"])):
        data = codec.encode(float(cols["delta"][k]), float(cols["v_delta"][k]),
                            float(cols["u"][k]), int(cols["phase"][k]), k)
        out.append(can.Message(timestamp=float(cols["t"][k]), arbitration_id=codec.frame_id,
                               is_extended_id=codec.frame_id > 0x7FF, data=data,
                               channel=channel, is_rx=False))
    return out


def _asc_date(t: float) -> str:
    dt = datetime.fromtimestamp(t, tz=UTC)
    return dt.strftime(f"%a %b %d %H:%M:%S.{dt.microsecond // 1000:03d} %Y")


def write_can_log(frames: list, path, force: bool = False) -> Path:
    """Write frames to ``path`` (.asc, .blf or .log by its suffix) with python-can's writer,
    through a temporary file renamed into place."""
    import can

    from models.files import check_writable, write_atomic

    p = Path(path)
    if p.suffix not in LOG_SUFFIXES:
        raise OutputError(f"{p}: a CAN log is .asc, .blf or .log (candump), not "
                          f"{p.suffix or 'no suffix'!r}")
    check_writable(p, force)
    tmp = p.with_name(f".{p.name}.writing{p.suffix}")
    writer = {".asc": can.ASCWriter, ".blf": can.BLFWriter,
              ".log": can.CanutilsLogWriter}[p.suffix]
    try:
        w = writer(str(tmp))
        for m in frames:
            w.on_message_received(m)
        w.stop()
        data = tmp.read_bytes()
    except OSError as e:
        raise OutputError(f"cannot write {p}: {e.strerror or e}") from e
    finally:
        tmp.unlink(missing_ok=True)
    if p.suffix == ".asc":  # python-can dates the header with the wall clock: use the frames'
        t0 = frames[0].timestamp if frames else 0.0
        lines = data.decode().split("\n")
        for i, line in enumerate(lines):
            if line.startswith("date "):
                lines[i] = f"date {_asc_date(t0)}"
            elif line.startswith("Begin Triggerblock "):
                lines[i] = f"Begin Triggerblock {_asc_date(t0)}"
        data = "\n".join(lines).encode()
    write_atomic(p, data, force)
    return p


@dataclass
class DecodedLog:
    """Frames read back: their times (s) and signals (scaled), and what was wrong."""

    t: np.ndarray
    signals: dict[str, np.ndarray]
    counter_errors: int = 0
    other_frames: int = 0
    errors: list[str] = field(default_factory=list)


def decode_frames(messages, codec: SetpointCodec, where: str = "bus") -> DecodedLog:
    """Decode the setpoint frames of ``messages`` (others counted); counter jumps counted;
    a bad checksum raises CanLogError naming the frame."""
    t, rows, prev, jumps, other = [], [], None, 0, 0
    for k, m in enumerate(messages):
        if m.arbitration_id != codec.frame_id or m.is_error_frame:
            other += 1
            continue
        vals = codec.decode(m.data, f"{where}: frame {k + 1} at {m.timestamp:.6f} s")
        c = int(vals["RollingCounter"])
        if prev is not None and c != (prev + 1) % COUNTER_MOD:
            jumps += 1
        prev = c
        t.append(float(m.timestamp))
        rows.append([vals[s] for s in SIGNALS])
    arr = np.array(rows, dtype=float).reshape(-1, len(SIGNALS))
    return DecodedLog(np.array(t), {s: arr[:, i] for i, s in enumerate(SIGNALS)}, jumps, other)


def read_can_log(path, codec: SetpointCodec) -> DecodedLog:
    """Read and decode a .asc / .blf / .log file (python-can's LogReader)."""
    import can

    p = Path(path)
    if not p.is_file():
        raise CanLogError(f"CAN log {p} not found")
    if p.suffix not in LOG_SUFFIXES:
        raise CanLogError(f"{p}: a CAN log is .asc, .blf or .log")
    try:
        msgs = list(can.LogReader(str(p)))
    except Exception as e:  # noqa: BLE001 - python-can's readers raise many types
        raise CanLogError(f"{p}: not a readable CAN log: {str(e)[:200]}") from e
    return decode_frames(msgs, codec, str(p))


def parse_bus(spec: str) -> tuple[str, str]:
    """(interface, channel) of ``--can INTERFACE[:CHANNEL]`` (e.g. ``virtual``,
    ``virtual:test``, ``socketcan:vcan0``)."""
    iface, _, chan = spec.partition(":")
    if not iface:
        raise RlpfDockError(f"--can {spec!r}: INTERFACE[:CHANNEL] expected (e.g. virtual)")
    return iface, chan or ("rlpf-dock" if iface == "virtual" else "can0")


class CanStreamer:
    """Sends one DockSetpoints frame per call of :meth:`send` on a python-can bus, stamped
    with the simulated time, and never sooner after the previous frame on the wall clock
    than their stamps differ: at most the controller's rate, exactly it while the simulation
    keeps up with real time (a frame more than a cycle behind is counted late)."""

    def __init__(self, codec: SetpointCodec, spec: str = "virtual", pace: bool = True):
        import can

        self.codec, self.pace = codec, pace
        self.interface, self.channel = parse_bus(spec)
        try:
            kw = {"preserve_timestamps": True} if self.interface == "virtual" else {}
            self.bus = can.Bus(interface=self.interface, channel=self.channel, **kw)
        except (can.CanError, ImportError, OSError, ValueError) as e:
            raise RlpfDockError(f"--can {spec}: cannot open the bus: {e}") from e
        self.count = 0
        self.wall0: float | None = None  # wall time (perf_counter) of the last frame sent
        self.t0 = 0.0  # its stamp (s)
        self.late = 0  # frames sent more than one cycle after their time
        self.wall_times: list[float] = []

    def send(self, t: float, delta: float, v_delta: float, u: float, phase: int) -> None:
        import can

        now = time.perf_counter()
        if self.wall0 is not None:
            due = self.wall0 + (t - self.t0)  # the previous frame's wall time + the stamp step
            if self.pace and due > now:
                time.sleep(due - now)
            elif now - due > (self.codec.cycle_time_s or 0.02):
                self.late += 1
        data = self.codec.encode(delta, v_delta, u, phase, self.count)
        self.bus.send(can.Message(timestamp=t, arbitration_id=self.codec.frame_id,
                                  is_extended_id=self.codec.frame_id > 0x7FF, data=data))
        self.wall0, self.t0 = time.perf_counter(), t
        self.wall_times.append(self.wall0)
        self.count += 1

    def summary(self) -> str:
        w = np.diff(self.wall_times)
        rate = f"{1.0 / np.median(w):.1f} Hz median" if len(w) else "n/a"
        late = (f", {self.late} late (more than a cycle after their time: the simulation "
                "behind real time)" if self.pace else " (not paced)")
        return (f"CAN: {self.count} {MESSAGE} frames on {self.interface}:{self.channel}, "
                f"wall-clock rate {rate}{late}")

    def close(self) -> None:
        self.bus.shutdown()
