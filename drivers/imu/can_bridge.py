"""IMU bridge over CAN: identifier map, 8-byte payload packing, parser, encoder, reader thread.

The same microcontroller bridge can send its samples on a classic CAN bus instead of the
serial line. A CAN frame carries what a serial bridge frame carries (sensor id, sequence
counter, timestamp, register words); :class:`CanBridgeParser` turns CAN frames back into
:class:`drivers.imu.bridge.BridgeFrame` objects, so the same decoders (``drivers.imu.decoder``) sit behind
both transports.

Identifier (29-bit extended, one frame per sensor chip per sample)::

    bits 28..24  prefix, default 0x01 (moves the whole range if the bus is shared)
    bits 23..16  sensor id (``drivers.imu.bridge``): 0x10 0x11 0x12 gyro x y z, 0x20
                 accelerometer, 0x30 magnetometer
    bits 15..0   sequence counter of that sensor (the full u16 of the serial frame)

    e.g. gyro z, seq 0x0102: 0x01120102; acceptance filter per sensor: mask 0x1FFF0000.
    Lower identifiers win arbitration: the gyros (0x10..0x12) before the accelerometer (0x20)
    before the magnetometer (0x30).

Data (little-endian)::

    bytes 0..1   t_us mod 2^16 (the low 16 bits of the serial frame's u32 timestamp)
    bytes 2..    the register words' significant bits, packed LSB first in word order;
                 the data length code tells how many of the optional words are present

Which bits of a word are significant is the chip's (``CAN_FIELDS`` of its module, the rows of
``drivers.imu.CHIPS``; a field is a list of (shift in the word, width) runs, or "signed13": a
two's complement value sign-extended from bit 12); those of the chips today:

    sensor   words (significant bits)                                       DLC by word count
    gyro     GYRO_OUT 15..0 (16), TEMP_OUT 15,14,11..0 (14), DIAG_STAT 9..0   1: 4, 2: 6, 3: 7
    acc      X, Y, Z bits 15..3 (13 each), TEMP bits 13..5 (9)              3: 7, 4: 8
    mag      X, Y, Z as 13-bit two's complement (-4096..4095), STATUS 1..0  3: 7, 4: 8

Bits that carry no data (ADIS TEMP_OUT bits 13, 12; SCA3000 low 3 bits; undefined DIAG_STAT
bits) are not sent and read back as zero; an HMC5843 word outside -4096..4095 (the device
never produces one) is sent as the overflow code -4096. For words as the device encoders make
them, encoder -> parser is exact.

Timestamp reconstruction: the parser extends the 16-bit timestamp against the newest frame of
any sensor (frames up to ``reorder_us`` older than it are placed before it, for arbitration
reordering), adding whole wraps (65.536 ms) as the same sensor's sequence counter and its
learned sample period predict, or as the host time elapsed predicts while the period is not
known yet. While any sensor is running (the gyros at 265 Hz) no wrap is ever ambiguous.
The extended timestamp starts at the first frame's low bits, so the reconstructed ``t_us``
differs from the bridge's by a constant multiple of 2^16: the clock fit does not care.

Recording and replay: :class:`CanReader` turns every received message into the 16-byte Linux
``struct can_frame`` layout (u32 id with bit 31 = extended, u8 length, 3 pad, 8 data) and
hands those bytes to the recorder and to :meth:`CanBridgeParser.feed`, which parses whole
16-byte records, so a CAN recording replays through the same parser.
"""

from __future__ import annotations

import struct
import time
from typing import Any, Callable

import can

from drivers.imu import all_chip_drivers
from drivers.imu.bridge import BridgeFrame
from drivers.transport import PortReader

ID_PREFIX_DEFAULT = 0x01
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF
RECORD = struct.Struct("<IB3x8s")          # Linux struct can_frame (classic CAN)
RECORD_LEN = RECORD.size                   # 16
T_MOD = 1 << 16

# sensor id -> its chip's CAN fields (module docstring) and its fewest words
FIELDS: dict[int, tuple] = {sid: chip.CAN_FIELDS for chip in all_chip_drivers() for sid in chip.SENSOR_IDS}
MIN_WORDS = {sid: chip.WORDS[0] for chip in all_chip_drivers() for sid in chip.SENSOR_IDS}


def _width(field) -> int:
    return 13 if field == "signed13" else sum(w for _, w in field)


def _dlc_table(fields, min_words) -> dict[int, int]:
    """word count -> DLC; the DLC of each count is distinct (checked at import)."""
    out = {}
    for n in range(min_words, len(fields) + 1):
        bits = sum(_width(f) for f in fields[:n])
        out[n] = 2 + (bits + 7) // 8
    assert len(set(out.values())) == len(out) and max(out.values()) <= 8
    return out


DLC_BY_WORDS = {sid: _dlc_table(FIELDS[sid], MIN_WORDS[sid]) for sid in FIELDS}
WORDS_BY_DLC = {sid: {d: n for n, d in t.items()} for sid, t in DLC_BY_WORDS.items()}
# per sensor: (field, its width in bits, its mask) in word order
_LAYOUT = {sid: tuple((f, _width(f), (1 << _width(f)) - 1) for f in fields) for sid, fields in FIELDS.items()}


def can_id(sensor_id: int, seq: int, prefix: int = ID_PREFIX_DEFAULT) -> int:
    return ((prefix & 0x1F) << 24) | ((sensor_id & 0xFF) << 16) | (seq & 0xFFFF)


def _pack_word(field, w: int) -> int:
    if field == "signed13":
        v = w - 0x10000 if w & 0x8000 else w
        if not -4096 <= v <= 4095:
            v = -4096                           # not a field value either way: overflow
        return v & 0x1FFF
    out, pos = 0, 0
    for shift, width in field:
        out |= ((w >> shift) & ((1 << width) - 1)) << pos
        pos += width
    return out


def _unpack_word(field, bits: int) -> int:
    if field == "signed13":
        return (bits | 0xE000) if bits & 0x1000 else bits
    w, pos = 0, 0
    for shift, width in field:
        w |= ((bits >> pos) & ((1 << width) - 1)) << shift
        pos += width
    return w


def encode_payload(sensor_id: int, t_us: int, words) -> bytes:
    """The data bytes of one sample (length = its DLC). ValueError for an unknown sensor id
    or a word count the layout does not have."""
    layout = _LAYOUT.get(sensor_id)
    if layout is None:
        raise ValueError(f"sensor id 0x{sensor_id:02X} has no CAN layout")
    n = len(words)
    dlc = DLC_BY_WORDS[sensor_id].get(n)
    if dlc is None:
        raise ValueError(f"sensor id 0x{sensor_id:02X}: {n} words, expected "
                         f"{min(DLC_BY_WORDS[sensor_id])}..{len(layout)}")
    acc, pos = 0, 0
    for (field, width, _), w in zip(layout, words):
        acc |= _pack_word(field, int(w) & 0xFFFF) << pos
        pos += width
    return (t_us % T_MOD).to_bytes(2, "little") + acc.to_bytes(dlc - 2, "little")


def decode_payload(sensor_id: int, data: bytes) -> tuple[int, tuple[int, ...]] | None:
    """(t_us mod 2^16, words) of a payload, or None if its length fits no word count."""
    n = WORDS_BY_DLC[sensor_id].get(len(data))
    if n is None:
        return None
    acc = int.from_bytes(data[2:], "little")
    words = []
    for field, width, mask in _LAYOUT[sensor_id][:n]:
        words.append(_unpack_word(field, acc & mask))
        acc >>= width
    return data[0] | (data[1] << 8), tuple(words)


def encode_message(frame: BridgeFrame, prefix: int = ID_PREFIX_DEFAULT):
    """A ``can.Message`` for one bridge frame."""
    return can.Message(arbitration_id=can_id(frame.sensor_id, frame.seq, prefix),
                       data=encode_payload(frame.sensor_id, frame.t_us, frame.words),
                       is_extended_id=True)


def encode_record(arbitration_id: int, data: bytes, extended: bool = True,
                  remote: bool = False, error: bool = False) -> bytes:
    """The 16-byte ``struct can_frame`` of one message (recording, replay, tests)."""
    flags = (CAN_EFF_FLAG if extended else 0) | (CAN_RTR_FLAG if remote else 0) | (CAN_ERR_FLAG if error else 0)
    return RECORD.pack((arbitration_id & CAN_EFF_MASK) | flags, len(data), bytes(data).ljust(8, b"\0"))


def message_record(msg) -> bytes:
    return encode_record(msg.arbitration_id, bytes(msg.data)[:msg.dlc], msg.is_extended_id,
                         msg.is_remote_frame, msg.is_error_frame)


class _SensorTime:
    __slots__ = ("ext_us", "seq", "period_us")

    def __init__(self, ext_us: int, seq: int):
        self.ext_us, self.seq, self.period_us = ext_us, seq, 0.0


class CanBridgeParser:
    """CAN frames (16-byte records, or ``can.Message`` via :meth:`feed_message`) -> BridgeFrame.

    Counters: ``frames``; rejections ``foreign`` (not an extended id of our prefix: other
    traffic on the bus), ``unknown_sensor``, ``bad_dlc``, ``remote_frames``, ``error_frames``,
    ``bad_records`` (a chunk that is not whole 16-byte records, or a length > 8); ``bytes``;
    ``crc_errors`` and ``resyncs`` stay 0 (the CAN controller checks the CRC, records are
    framed) and exist for the common parser interface.
    """

    def __init__(self, prefix: int = ID_PREFIX_DEFAULT, reorder_us: int = 8192):
        self.prefix = prefix & 0x1F
        self.reorder_us = reorder_us
        self._ext_us: int | None = None         # extended device time of the newest frame
        self._rx_ns = 0
        self._sensors: dict[int, _SensorTime] = {}
        self.counters = {"bytes": 0, "frames": 0, "crc_errors": 0, "resyncs": 0, "foreign": 0,
                         "unknown_sensor": 0, "bad_dlc": 0, "remote_frames": 0,
                         "error_frames": 0, "bad_records": 0}

    def feed(self, data: bytes, t_rx_ns: int = 0) -> list[BridgeFrame]:
        c = self.counters
        c["bytes"] += len(data)
        n, rest = divmod(len(data), RECORD_LEN)
        if rest:
            c["bad_records"] += 1
            return []
        out = []
        for i in range(n):
            raw_id, length, payload = RECORD.unpack_from(data, i * RECORD_LEN)
            if length > 8:
                c["bad_records"] += 1
                continue
            f = self._frame(raw_id & CAN_EFF_MASK, bool(raw_id & CAN_EFF_FLAG),
                            bool(raw_id & CAN_RTR_FLAG), bool(raw_id & CAN_ERR_FLAG),
                            payload[:length], t_rx_ns)
            if f is not None:
                out.append(f)
        return out

    def feed_message(self, msg, t_rx_ns: int = 0) -> list[BridgeFrame]:
        return self.feed(message_record(msg), t_rx_ns)

    def _frame(self, arb_id: int, extended: bool, remote: bool, error: bool, data: bytes,
               t_rx_ns: int) -> BridgeFrame | None:
        c = self.counters
        if error:
            c["error_frames"] += 1
            return None
        if not extended or (arb_id >> 24) != self.prefix:
            c["foreign"] += 1
            return None
        if remote:
            c["remote_frames"] += 1
            return None
        sid = (arb_id >> 16) & 0xFF
        if sid not in FIELDS:
            c["unknown_sensor"] += 1
            return None
        dec = decode_payload(sid, data)
        if dec is None:
            c["bad_dlc"] += 1
            return None
        t16, words = dec
        seq = arb_id & 0xFFFF
        ext = self._extend(sid, seq, t16, t_rx_ns)
        c["frames"] += 1
        return BridgeFrame(sid, seq, ext & 0xFFFFFFFF, words, t_rx_ns)

    def _extend(self, sid: int, seq: int, t16: int, t_rx_ns: int) -> int:
        last = self._ext_us
        st = self._sensors.get(sid)
        if last is None:
            ext = t16
        else:
            r = self.reorder_us
            base = last + ((t16 - last + r) % T_MOD) - r
            ds = (seq - st.seq) % 0x10000 if st is not None else 0
            if st is not None and st.period_us > 0.0 and 0 < ds < 0x8000:
                pred = st.ext_us + ds * st.period_us
            else:
                pred = last + (t_rx_ns - self._rx_ns) / 1000.0
            ext = base + max(0, round((pred - base) / T_MOD)) * T_MOD
        if st is None:
            self._sensors[sid] = _SensorTime(ext, seq)
        else:
            ds = (seq - st.seq) % 0x10000
            if 0 < ds < 0x8000 and ext > st.ext_us:
                p = (ext - st.ext_us) / ds
                if st.period_us == 0.0:
                    st.period_us = p
                elif abs(p - st.period_us) < 0.25 * st.period_us:
                    st.period_us += 0.05 * (p - st.period_us)
            st.ext_us, st.seq = ext, seq
        if last is None or ext >= last:
            self._ext_us, self._rx_ns = ext, t_rx_ns
        return ext


def bus_factory(interface: str, channel: str) -> Callable[[], Any]:
    """Opens ``can.Bus(interface=..., channel=...)``: socketcan in production, ``virtual``
    (in-process only) in tests."""
    def open_bus():
        return can.Bus(interface=interface, channel=channel)
    return open_bus


class CanReader(PortReader):
    """Reader thread of one CAN bus (python-can): messages -> records -> recorder, parser, sink.

    ``bus_factory()`` opens the bus (``can.Bus(interface=..., channel=...)``). A bus that cannot
    be opened or fails while open is shut down and retried with exponential back-off; the
    thread never dies of it (:class:`drivers.transport.PortReader`). ``status()`` has the same
    shape as ``SerialReader.status()``.
    """

    def __init__(self, name: str, bus_factory: Callable[[], Any], parser: CanBridgeParser,
                 sink: Callable[[Any, int], None], *, recorder=None,
                 clock: Callable[[], int] = time.monotonic_ns, timeout_s: float = 0.05,
                 backoff_s: tuple[float, float] = (0.1, 2.0), url: str = ""):
        super().__init__(name, url, parser, sink, recorder=recorder, clock=clock, backoff_s=backoff_s)
        self.bus_factory = bus_factory
        self.timeout_s = timeout_s

    def _open(self):
        return self.bus_factory()

    def _read(self, bus) -> bytes:
        msg = bus.recv(self.timeout_s)
        return b"" if msg is None else message_record(msg)

    def _close(self, bus) -> None:
        bus.shutdown()
