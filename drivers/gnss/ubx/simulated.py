"""A simulated u-blox 8 or 9 (``drivers.gnss.simulated`` says what the simulator gives it).

On the wire: each epoch RXM-RAWX (every satellite of the epoch, whatever its system, with
subHalfCyc as the simulator says) and NAV-PVT. RXM-SFRBX through the drivers' encoders, for each
tracked satellite, at the end of each piece of its message as it is broadcast; only the pieces
that carry the ephemeris:

* GPS and QZSS LNAV: subframes 1-3 of each 30 s frame (6 s each, GPS time);
* Galileo I/NAV: word types 2, 4, 1, 3, 5 in the 2 s pages starting 0, 2, 20, 22, 24 s into each
  30 s GST subframe (the slots E1-B uses for them on the real log; the other words are not sent);
* BeiDou D1 (MEO, IGSO): subframes 1-3 of each 30 s frame (6 s each, BDT = GPST - 14 s);
* BeiDou D2 (GEO): the subframe-1 page of each 3 s frame (pages 1-10 over 30 s, 0.6 s each).

With ``ephemeris_at_start`` the pieces of the cycle before the start come right after the first
RAWX (whose week dates them). The ephemerides are the sky's (``Sky.ephemeris(sv, ...)``) on each
message's LSB grid, so the decoders give back exactly the simulator's orbits.

Commands: a CFG command is answered with ACK-ACK, except CFG-VALSET on a u-blox 8
(``ubx_generation = "8"``, the default), which is refused with ACK-NAK. A u-blox 8 answers an
AID-EPH poll (GPS only: all SVs, one AID-EPH per PRN 1-32; or one SV) from the ephemerides of the
GPS satellites it tracked at the latest epoch before the poll (the current broadcast ones,
:func:`drivers.gnss.ubx.codec.aid_eph_from_ephemeris`), the others with the 8-byte empty form;
a u-blox 9 has no AID-EPH and ignores the poll.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

from core.gnss.signals import is_beidou_geo
from core.gnss.timescales import BDT_TO_GPST_S
from drivers.gnss import beidou_d1d2, galileo_inav
from drivers.gnss.lnav import encode_subframes
from drivers.gnss.simulated import SimulatedEpoch, Sky
from drivers.gnss.ubx.codec import (aid_eph_from_ephemeris, decode_aid_eph_poll, encode_ack,
                                    encode_aid_eph, encode_nav_pvt, encode_rawx, encode_sfrbx,
                                    nav_pvt_from_position, rawx_from_epoch)
from drivers.gnss.ubx.framing import UbxFramer
from drivers.gnss.ubx.messages import CLS_AID, CLS_CFG, ID_AID_EPH, ID_CFG_VALSET
from drivers.gnss.ubx.records import AidEphRaw, SfrbxRaw

SUBFRAME_S = 6.0
FRAME_S = 30.0
TRACKED_HISTORY = 32                # epochs of tracked-satellite history kept
SEND_DELAY_S = 0.08                 # a piece goes out this long after it ended on the air
# Galileo I/NAV: page start within the 30 s subframe -> word type (the real E1-B slots)
INAV_SLOTS = {0.0: 2, 2.0: 4, 20.0: 1, 22.0: 3, 24.0: 5}
INAV_PAGE_S = 2.0
D2_PAGE_S, D2_SUBFRAME_S = 3.0, 0.6
# (gnssId, sigId) of the SFRBX of each system's message
_SFRBX_IDS = {"G": (0, 0), "J": (5, 0), "E": (2, 1), "C": (3, 0), "C-GEO": (3, 1)}


@dataclass(frozen=True)
class SimulatedOptions:
    """The u-blox keys of a scenario's ``[gnss.x]`` (``type = "ubx"``)."""

    # the generation the receiver answers as: "8" refuses CFG-VALSET (NAK), acknowledges
    # CFG-RATE/CFG-MSG and answers AID-EPH polls; "9" acknowledges every CFG command and has
    # no AID-EPH
    ubx_generation: Literal["8", "9"] = "8"


def _next_boundary(t_s: float, period_s: float, offset_s: float = 0.0) -> float:
    """The first time > t_s of the form offset + k * period."""
    return offset_s + (math.floor((t_s - offset_s) / period_s) + 1) * period_s


class SimulatedReceiver:
    """The simulated u-blox of one port (see the module docstring)."""

    def __init__(self, options: SimulatedOptions, sky: Sky, ephemeris_at_start: bool):
        self.generation = options.ubx_generation
        self.sky = sky
        self.ephemeris_at_start = ephemeris_at_start
        self._commands = UbxFramer()
        self._tracked_hist: list[tuple[float, dict]] = []        # (t_s, sv -> (el, az)) per epoch
        self._first_out_s: float | None = None
        _, tow0 = sky.gps_time(0.0)
        self._tow0 = tow0
        # scenario time of the next end of a piece, per message kind (end times in GPS time of
        # week: LNAV subframes every 6 s, I/NAV pages every 2 s, D1 every 6 s and D2 pages
        # every 3 s at BDT boundaries, + 0.6 s for a D2 subframe)
        self._next = {"lnav": _next_boundary(tow0, SUBFRAME_S) - tow0,
                      "inav": _next_boundary(tow0, INAV_PAGE_S) - tow0,
                      "d1": _next_boundary(tow0, SUBFRAME_S, BDT_TO_GPST_S) - tow0,
                      "d2": _next_boundary(tow0 - D2_SUBFRAME_S, D2_PAGE_S, BDT_TO_GPST_S) + D2_SUBFRAME_S - tow0}
        self._pieces: dict[tuple, list[list[int]] | None] = {}

    # ---- commands ----
    def answer(self, data: bytes, now_s: float) -> list[bytes]:
        out = []
        for cls, mid, payload in self._commands.feed(data):
            if cls == CLS_CFG:
                refuse = self.generation == "8" and mid == ID_CFG_VALSET
                out.append(encode_ack(cls, mid, not refuse))
            elif (cls, mid) == (CLS_AID, ID_AID_EPH) and self.generation == "8":
                try:
                    svid = decode_aid_eph_poll(payload)
                except ValueError:
                    continue                      # an AID-EPH upload, not a poll: ignored
                out.append(self._aid_eph_answer(svid, now_s))
        return out

    def _aid_eph_answer(self, svid: int | None, now_s: float) -> bytes:
        past = [g for t_ep, g in self._tracked_hist if t_ep <= now_s]
        tracked = past[-1] if past else {}
        week, tow = self.sky.gps_time(now_s)
        out = []
        for prn in ([svid] if svid is not None else range(1, 33)):
            sv = f"G{prn:02d}"
            eph = self.sky.ephemeris(sv, week, tow) if sv in tracked else None
            raw = (aid_eph_from_ephemeris(eph, (int(tow) // 6 + 1) % 100_800) if eph is not None
                   else AidEphRaw(prn, 0))
            out.append(encode_aid_eph(raw))
        return b"".join(out)

    # ---- output ----
    def epoch_messages(self, e: SimulatedEpoch) -> list[bytes]:
        self._tracked_hist.append((e.t_s, e.el_az_deg))
        del self._tracked_hist[:-TRACKED_HISTORY]
        if self._first_out_s is None:
            self._first_out_s = e.t_ready_s
        raw = rawx_from_epoch(e.epoch)
        meas = tuple(dataclasses.replace(m, trk_stat=m.trk_stat | (8 if e.sub_half_cycle.get(s.sv) else 0))
                     for m, s in zip(raw.meas, e.epoch.sats))
        return [encode_rawx(dataclasses.replace(raw, meas=meas)),
                encode_nav_pvt(nav_pvt_from_position(e.position, e.epoch.gps_week, num_sv=len(e.epoch.sats)))]

    def _tracked_at(self, t_s: float) -> dict:
        tracked = [g for t_ep, g in self._tracked_hist if t_ep <= t_s]
        return tracked[-1] if tracked else {}

    def navigation_messages(self, t0_s: float, t1_s: float) -> list[tuple[float, bytes]]:
        out: list[tuple[float, bytes]] = []
        if t0_s == 0.0 and self.ephemeris_at_start:
            self._history(self._first_out_s + 1e-3, out)
        step = {"lnav": SUBFRAME_S, "inav": INAV_PAGE_S, "d1": SUBFRAME_S, "d2": D2_PAGE_S}
        while True:
            kind = min(self._next, key=self._next.get)
            t_end = self._next[kind]
            if t_end >= t1_s:
                break
            self._next[kind] += step[kind]
            week, tow = self.sky.gps_time(t_end)
            tracked = sorted(self._tracked_at(t_end))
            if kind == "lnav":
                self._lnav(week, tow, tracked, t_end, out)
            elif kind == "inav":
                self._inav(week, tow, tracked, t_end, out)
            elif kind == "d1":
                self._d1(week, tow, tracked, t_end, out)
            else:
                self._d2(week, tow, tracked, t_end, out)
        out.sort(key=lambda m: m[0])
        return out

    def _emit(self, out: list, t_s: float, key: str, prn: int, chn: int, words) -> None:
        gnss_id, sig_id = _SFRBX_IDS[key]
        out.append((t_s, encode_sfrbx(SfrbxRaw(gnss_id, prn, sig_id, 0, chn, 2, tuple(words)))))

    def _lnav(self, week: int, tow: float, tracked: list, t_end: float, out: list) -> None:
        sub_id = int(round(tow / SUBFRAME_S)) % 5 or 5              # subframe that just ended
        if sub_id > 3:
            return
        frame_tow = tow - SUBFRAME_S * sub_id
        for chn, sv in enumerate(tracked):
            if sv[0] in "GJ":
                words = self._piece(sv, week, frame_tow)
                if words is not None:
                    self._emit(out, t_end + SEND_DELAY_S, sv[0], int(sv[1:]), chn, words[sub_id - 1])

    def _inav(self, week: int, tow: float, tracked: list, t_end: float, out: list) -> None:
        start = (tow - INAV_PAGE_S) % FRAME_S
        wt = INAV_SLOTS.get(round(start, 6))
        if wt is None:
            return
        sub_tow = tow - INAV_PAGE_S - start                          # GST start of the 30 s subframe
        for chn, sv in enumerate(tracked):
            if sv[0] == "E":
                pages = self._piece(sv, week, sub_tow)
                if pages is not None:
                    self._emit(out, t_end + SEND_DELAY_S, "E", int(sv[1:]), chn, pages[wt - 1])

    def _d1(self, week: int, tow: float, tracked: list, t_end: float, out: list) -> None:
        bdt = tow - BDT_TO_GPST_S
        sub_id = int(round(bdt / SUBFRAME_S)) % 5 or 5
        if sub_id > 3:
            return
        frame_tow = tow - SUBFRAME_S * sub_id                        # GPS time of the frame start
        for chn, sv in enumerate(tracked):
            if sv[0] == "C" and not is_beidou_geo("C", int(sv[1:])):
                words = self._piece(sv, week, frame_tow)
                if words is not None:
                    self._emit(out, t_end + SEND_DELAY_S, "C", int(sv[1:]), chn, words[sub_id - 1])

    def _d2(self, week: int, tow: float, tracked: list, t_end: float, out: list) -> None:
        page_start_bdt = tow - D2_SUBFRAME_S - BDT_TO_GPST_S
        pnum = int(round(page_start_bdt / D2_PAGE_S)) % 10 + 1
        cycle_tow = tow - D2_SUBFRAME_S - D2_PAGE_S * (pnum - 1)     # GPS time of page 1
        for chn, sv in enumerate(tracked):
            if sv[0] == "C" and is_beidou_geo("C", int(sv[1:])):
                pages = self._piece(sv, week, cycle_tow)
                if pages is not None:
                    self._emit(out, t_end + SEND_DELAY_S, "C-GEO", int(sv[1:]), chn, pages[pnum - 1])

    def _history(self, t_s: float, out: list) -> None:
        """The ephemeris pieces of the cycle before the start (``ephemeris_at_start``)."""
        week, tow = self.sky.gps_time(0.0)
        geo = self._tracked_hist[0][1] if self._tracked_hist else {}
        for chn, sv in enumerate(sorted(geo)):
            system = sv[0]
            if system in "GJE":
                start = math.floor(tow / FRAME_S) * FRAME_S - FRAME_S
            elif system == "C":
                start = math.floor((tow - BDT_TO_GPST_S) / FRAME_S) * FRAME_S - FRAME_S + BDT_TO_GPST_S
            else:
                continue
            pieces = self._piece(sv, week, start)
            if pieces is None:
                continue
            key = "C-GEO" if system == "C" and is_beidou_geo("C", int(sv[1:])) else system
            if system == "E":
                pieces = [pieces[k - 1] for k in (2, 4, 1, 3, 5)]
            for words in pieces:
                self._emit(out, t_s, key, int(sv[1:]), chn, words)

    def _piece(self, sv: str, week: int, start_tow: float):
        """The encoded pieces of ``sv``'s message for the cycle starting at GPS time of week
        ``start_tow`` (LNAV: subframes 1-3; I/NAV: pages of word types 1-5; D1: subframes 1-3;
        D2: subframe-1 pages 1-10), None if the sky has no ephemeris for it."""
        key = (sv, start_tow)
        if key not in self._pieces:
            eph = self.sky.ephemeris(sv, week, start_tow)
            if eph is None:
                self._pieces[key] = None
            elif sv[0] in "GJ":
                self._pieces[key] = encode_subframes(eph, start_tow % 604800.0)
            elif sv[0] == "E":
                self._pieces[key] = galileo_inav.encode_pages(eph, (start_tow + 24.0) % 604800.0)
            else:
                self._pieces[key] = beidou_d1d2.encode_frames(eph, int(round(start_tow - BDT_TO_GPST_S)) % 604800)
        return self._pieces[key]

