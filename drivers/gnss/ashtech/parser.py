"""The Ashtech parser (:class:`AshtechParser`, the ``drivers.parser.FrameParser`` interface).

The stream is scanned for ``$``. A binary message of a known id is accepted when CR LF sits
where the layout puts it and the checksum matches. A message whose length disagrees with the
layout (for example the 52-byte MCA that GNSSTk's decoder expects) is not parsed: it is counted
as ``layout_mismatch`` plus ``layout_<ID>_<n>`` with its measured length ``n`` (the distance to
the CR LF that precedes the next ``$``), or as ``ascii_format`` when the receiver sends the
ASCII form; a message cut short by the next one is counted as ``truncated``;
:attr:`AshtechParser.last_rejection` says it in words. Text sentences are
recognised (:mod:`drivers.gnss.nmea_scan`): ``$PASHR,ACK`` / ``$PASHR,NAK`` become
:class:`AshtechReply` frames (given to the reply queue of a running configuration,
``drivers.gnss.ashtech.config``, instead), other sentences are counted. After any
rejection the scan resumes one byte after the rejected ``$``, so no good message is lost.

Epochs. MCA carries one satellite per message, with a sequence tag (50 ms units modulo
30 min, GPS time) and ``left`` = records still to come in this epoch. An epoch is the run of
records with one sequence tag: it is issued at the record with ``left == 0``, or, if that one
was lost, when a record with another tag arrives (counted ``mca_epochs_incomplete``). MCA has
no week or time of week: the tag is placed on the absolute GPS time scale next to an anchor,
which is the last PBN time (rcvtime, ms of week) or the previous epoch; the week comes from
the last SNV or the constructor's ``week_hint``. Epochs that arrive before the first anchor (a
PBN and a week, in either order) are kept, up to :data:`MAX_UNTIMED_EPOCHS`, and issued as
soon as it exists; older ones are dropped (``mca_no_time``). The mapping of each record is in
``drivers.gnss.ashtech.messages``.
"""

from __future__ import annotations

import math

from core.constants import C_MPS
from core.frames import GnssEpoch, ReceiverPosition, SatObservation
from drivers.gnss import nmea_scan
from drivers.gnss.ashtech.messages import (CRLF, HEADER, HEADER_LEN, LENGTHS, POLARITY_KNOWN, SEQ_MS,
                                           SEQ_PERIOD_MS, WARN_CP_QUESTIONABLE, WARN_LOCK_RESET,
                                           WARN_LOSS_OF_LOCK, WARN_PR_QUESTIONABLE, WEEK_MS, AshtechReply,
                                           McaRecord, PbnRaw, SnvRaw, decode_body, ephemeris_from_snv)
from drivers.gnss.lnav import resolve_week
from drivers.gnss.replies import CONFIG_COUNTERS
from drivers.parser import SkipCounter

MAX_SCAN = 512                       # how far a mis-sized message is followed to measure it
_MAX_LAYOUT_KEYS = 8
MAX_UNTIMED_EPOCHS = 4               # epochs kept while waiting for the first time anchor


def _nearest(value: int, period: int, ref: float) -> int:
    """``value`` plus the multiple of ``period`` that brings it nearest to ``ref``."""
    return value + period * round((ref - value) / period)



class AshtechParser(SkipCounter):
    """Incremental parser of $PASHR,MCA / PBN / SNV streams (see the module docstring)."""

    def __init__(self, receiver_id: str = "a", week_hint: int | None = None):
        self.receiver_id = receiver_id
        self._buf = bytearray()
        self._skipping = False
        self._week: int | None = week_hint
        self._anchor_ms: int | None = None          # absolute GPS time, ms since the GPS epoch
        self._pending: list[McaRecord] = []
        self._pending_t_rx_ns = 0
        self._pbn_tow_ms: int | None = None          # a PBN time seen before any week
        self._untimed: list[tuple[list[McaRecord], int]] = []
        self._last_phase: dict[int, tuple[int, float]] = {}   # prn -> (t_ms, phase cyc)
        self._issued: dict[int, tuple[int, int, int]] = {}
        self.last_rejection = ""
        self.replies = None                       # a drivers.gnss.replies.ReplyQueue while configuring
        self.config_status: dict = {}
        self.counters: dict[str, int] = {
            "bytes": 0, "frames": 0, "crc_errors": 0, "resyncs": 0, "skipped_bytes": 0,
            "layout_mismatch": 0, "ascii_format": 0, "truncated": 0, "unknown_message": 0, "nmea": 0,
            "mca": 0, "pbn": 0, "snv": 0, "acks": 0, "naks": 0, "epochs": 0,
            "mca_epochs_incomplete": 0, "mca_no_time": 0, "mca_no_measurement": 0,
            "doppler_sign_suspect": 0, "positions": 0, "pbn_no_fix": 0, "ephemerides": 0,
            "eph_repeats": 0, **dict.fromkeys(CONFIG_COUNTERS, 0),
        }

    # -- byte level --
    def _reject(self, counter: str, why: str) -> None:
        self.counters[counter] += 1
        self.last_rejection = why

    def feed(self, data: bytes, t_rx_ns: int = 0) -> list:
        c = self.counters
        c["bytes"] += len(data)
        buf = self._buf
        buf += data
        out: list = []
        pos, n = 0, len(buf)
        while True:
            j = buf.find(b"$", pos)
            if j < 0:
                self._count_skip(n - pos)
                pos = n
                break
            self._count_skip(j - pos)
            pos = j
            step = self._message(buf, j, n, t_rx_ns, out)
            if step == 0:                       # need more bytes
                break
            if step > 0:
                c["frames"] += 1
                self._skipping = False
                pos = j + step
            else:                               # rejected: resume after this '$'
                self._count_skip(1)
                pos = j + 1
        if pos:
            del buf[:pos]
        return out

    def _message(self, buf: bytearray, j: int, n: int, t_rx_ns: int, out: list) -> int:
        """Length of the good message at ``j``, 0 to wait for more bytes, -1 if rejected."""
        avail = n - j
        head = bytes(buf[j:j + HEADER_LEN])
        if not HEADER.startswith(head[:7]):
            return self._text(buf, j, n, t_rx_ns, out)
        if avail < HEADER_LEN:
            return 0
        mid = head[7:10]
        length = LENGTHS.get(mid)
        if length is None or head[10:11] != b",":
            return self._text(buf, j, n, t_rx_ns, out)
        name = mid.decode()
        # another message starting inside this one's span: this one was cut short, or it ends
        # (CR LF) early because its layout is shorter than the G12/DG14 one
        k = buf.find(HEADER, j + 1, min(n, j + length))
        if k >= 0:
            if buf[k - 2:k] == CRLF:
                return self._layout_mismatch(buf, j, k - j, name, length)
            self._reject("truncated", f"{name}: cut short after {k - j} bytes by the next message")
            return -1
        if avail < length:
            return 0
        if buf[j + length - 2:j + length] == CRLF:
            frame = bytes(buf[j:j + length])
            if self._binary(mid, frame[HEADER_LEN:-2], t_rx_ns, out):
                return length
            self._reject("crc_errors", f"{name}: checksum mismatch")
            return -1
        # CR LF is not where the layout puts it: measure the message up to the next "\r\n$".
        k = buf.find(b"\r\n$", j + HEADER_LEN, min(n, j + MAX_SCAN))
        if k < 0 and avail < MAX_SCAN:
            return 0
        return self._layout_mismatch(buf, j, k + 2 - j if k >= 0 else None, name, length)

    def _layout_mismatch(self, buf: bytearray, j: int, size: int | None, name: str, expected: int) -> int:
        """Report a message of ``size`` bytes (None: longer than MAX_SCAN) that the layout does not fit."""
        if size is not None and all(0x20 <= x < 0x7F for x in buf[j + HEADER_LEN:j + size - 2]):
            self._reject("ascii_format", f"{name}: ASCII form received ({size} bytes); enable the binary form")
            return -1
        self._reject("layout_mismatch",
                     f"{name}: {size if size is not None else f'> {MAX_SCAN}'} bytes on the wire, "
                     f"the G12/DG14 layout has {expected}; not parsed")
        key = f"layout_{name}_{size if size is not None else 'long'}"
        if key in self.counters or sum(k.startswith("layout_") for k in self.counters) <= _MAX_LAYOUT_KEYS:
            self.counters[key] = self.counters.get(key, 0) + 1
        return -1

    def _text(self, buf: bytearray, j: int, n: int, t_rx_ns: int, out: list) -> int:
        state, stop = nmea_scan.match(buf, j, n)
        if state == nmea_scan.NEED_MORE:
            return 0
        if state == nmea_scan.BAD:
            if buf.startswith(HEADER, j):
                self._reject("unknown_message", f"$PASHR,{bytes(buf[j + 7:j + 10])!r}: not a known message")
            return -1
        line = bytes(buf[j:stop])
        if line.startswith(b"$PASHR,ACK*") or line.startswith(b"$PASHR,NAK*"):
            ok = line[7:10] == b"ACK"
            self.counters["acks" if ok else "naks"] += 1
            replies = self.replies                # read once: the configuration thread resets it
            if replies is not None:
                replies.put(AshtechReply(ok, t_rx_ns))
            else:
                out.append(AshtechReply(ok, t_rx_ns))
        else:
            self.counters["nmea"] += 1
        return stop - j

    def _binary(self, mid: bytes, body: bytes, t_rx_ns: int, out: list) -> bool:
        record = decode_body(mid, body)
        if record is None:
            return False
        if isinstance(record, McaRecord):
            self.counters["mca"] += 1
            self._mca(record, t_rx_ns, out)
        elif isinstance(record, PbnRaw):
            self.counters["pbn"] += 1
            self._pbn(record, t_rx_ns, out)
        else:
            self.counters["snv"] += 1
            self._snv(record, t_rx_ns, out)
        return True

    # -- message level --
    def _pbn(self, r: PbnRaw, t_rx_ns: int, out: list) -> None:
        c = self.counters
        if r.x_m == 0.0 and r.y_m == 0.0 and r.z_m == 0.0 or not 0 <= r.rcvtime_ms < WEEK_MS:
            c["pbn_no_fix"] += 1
            return
        c["positions"] += 1
        out.append(ReceiverPosition(self.receiver_id, r.rcvtime_ms * 1e-3, (r.x_m, r.y_m, r.z_m),
                                    clock_bias_m=float(r.clock_m), t_rx_ns=t_rx_ns))
        if self._anchor_ms is not None:
            self._set_anchor(_nearest(r.rcvtime_ms, WEEK_MS, self._anchor_ms), out)
        elif self._week is not None:
            self._set_anchor(self._week * WEEK_MS + r.rcvtime_ms, out)
        else:
            self._pbn_tow_ms = r.rcvtime_ms              # anchored once a week is known

    def _snv(self, r: SnvRaw, t_rx_ns: int, out: list) -> None:
        c = self.counters
        eph = ephemeris_from_snv(r, self._week, t_rx_ns)
        key = (eph.iode, eph.iodc, r.toe_s)
        if self._issued.get(eph.prn) == key:
            c["eph_repeats"] += 1
        else:
            self._issued[eph.prn] = key
            c["ephemerides"] += 1
            out.append(eph)
        if self._week is None:
            wn = r.wn if r.wn >= 1024 else resolve_week(r.wn, None)
            self._week = wn
            if self._anchor_ms is None and self._pbn_tow_ms is not None:
                self._set_anchor(_nearest(self._pbn_tow_ms, WEEK_MS, wn * WEEK_MS + r.tow_s * 1000), out)

    def _set_anchor(self, t_ms: int, out: list) -> None:
        """A known absolute time: issue the epochs that were waiting for one."""
        self._anchor_ms = t_ms
        self._week = t_ms // WEEK_MS
        untimed, self._untimed = self._untimed, []
        for recs, t_rx_ns in untimed:
            self._issue(recs, t_rx_ns, out)

    def _mca(self, r: McaRecord, t_rx_ns: int, out: list) -> None:
        if self._pending and r.seq != self._pending[0].seq:
            self.counters["mca_epochs_incomplete"] += 1
            self._flush(out)
        self._pending.append(r)
        self._pending_t_rx_ns = t_rx_ns
        if r.left == 0:
            self._flush(out)

    def _flush(self, out: list) -> None:
        recs, self._pending = self._pending, []
        if self._anchor_ms is not None:
            self._issue(recs, self._pending_t_rx_ns, out)
            return
        self._untimed.append((recs, self._pending_t_rx_ns))
        if len(self._untimed) > MAX_UNTIMED_EPOCHS:
            del self._untimed[0]
            self.counters["mca_no_time"] += 1

    def _issue(self, recs: list[McaRecord], t_rx_ns: int, out: list) -> None:
        c = self.counters
        t_ms = _nearest(recs[0].seq * SEQ_MS, SEQ_PERIOD_MS, self._anchor_ms)
        self._anchor_ms = t_ms
        sats = []
        for r in recs:
            if r.goodbad == 0:
                c["mca_no_measurement"] += 1
                continue
            cp_ok = not r.warning & WARN_CP_QUESTIONABLE
            pr_ok = not r.warning & WARN_PR_QUESTIONABLE
            slip = bool(r.warning & (WARN_LOSS_OF_LOCK | WARN_LOCK_RESET))
            doppler_hz = -r.doppler_1e4hz * 1e-4
            if cp_ok:
                self._check_doppler_sign(r.prn, t_ms, r.full_phase_cyc, doppler_hz, slip)
            sats.append(SatObservation(
                prn=r.prn, pseudorange_m=r.raw_range_s * C_MPS if pr_ok else math.nan,
                carrier_phase_cyc=r.full_phase_cyc if cp_ok else math.nan, doppler_hz=doppler_hz,
                cn0_dbhz=float(r.ireg), pr_valid=pr_ok, cp_valid=cp_ok,
                half_cycle_resolved=r.polarity_known == POLARITY_KNOWN, slip=slip))
        c["epochs"] += 1
        week, tow_ms = divmod(t_ms, WEEK_MS)
        out.append(GnssEpoch(self.receiver_id, int(week), tow_ms * 1e-3, t_rx_ns, tuple(sats)))

    def _check_doppler_sign(self, prn: int, t_ms: int, phase: float, doppler_hz: float, slip: bool) -> None:
        prev = self._last_phase.get(prn)
        self._last_phase[prn] = (t_ms, phase)
        if prev is None or slip or abs(doppler_hz) < 100.0:
            return
        dt_s = (t_ms - prev[0]) * 1e-3
        if not 0.0 < dt_s <= 2.0:
            return
        rate = (phase - prev[1]) / dt_s                 # RINEX: d(phase)/dt = -doppler
        if abs(rate + doppler_hz) > abs(rate - doppler_hz):
            self.counters["doppler_sign_suspect"] += 1

