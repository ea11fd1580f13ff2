"""A simulated u-blox 8 or 9 (``drivers.gnss.simulated`` says what the simulator gives it).

On the wire: each epoch RXM-RAWX (GPS L1 C/A, subHalfCyc as the simulator says) and NAV-PVT;
RXM-SFRBX for each tracked satellite at the end of each subframe 1-3 as it is broadcast (6 s
subframes, the subframe that just ended), and with ``ephemeris_at_start`` the subframes 1-3 of
the frame before the start right after the first RAWX (whose week dates them).

Commands: a CFG command is answered with ACK-ACK, except CFG-VALSET on a u-blox 8
(``ubx_generation = "8"``, the default), which is refused with ACK-NAK. A u-blox 8 answers an
AID-EPH poll (all SVs: one AID-EPH per PRN 1-32; or one SV) from the ephemerides of the
satellites it tracked at the latest epoch before the poll (the current broadcast ones,
:func:`drivers.gnss.ubx.codec.aid_eph_from_ephemeris`), the others with the 8-byte empty form;
a u-blox 9 has no AID-EPH and ignores the poll.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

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


@dataclass(frozen=True)
class SimulatedOptions:
    """The u-blox keys of a scenario's ``[gnss.x]`` (``type = "ubx"``)."""

    # the generation the receiver answers as: "8" refuses CFG-VALSET (NAK), acknowledges
    # CFG-RATE/CFG-MSG and answers AID-EPH polls; "9" acknowledges every CFG command and has
    # no AID-EPH
    ubx_generation: Literal["8", "9"] = "8"


class SimulatedReceiver:
    """The simulated u-blox of one port (see the module docstring)."""

    def __init__(self, options: SimulatedOptions, sky: Sky, ephemeris_at_start: bool):
        self.generation = options.ubx_generation
        self.sky = sky
        self.ephemeris_at_start = ephemeris_at_start
        self._commands = UbxFramer()
        self._tracked_hist: list[tuple[float, dict]] = []        # (t_s, prn -> (el, az)) per epoch
        self._first_out_s: float | None = None
        _, tow0 = sky.gps_time(0.0)
        self._next_subframe_s = (math.floor(tow0 / SUBFRAME_S) + 1) * SUBFRAME_S - tow0
        self._words: dict[tuple[int, float], list[list[int]] | None] = {}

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
            eph = self.sky.ephemeris(prn, week, tow) if prn in tracked else None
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
        meas = tuple(dataclasses.replace(m, trk_stat=m.trk_stat | (8 if e.sub_half_cycle.get(m.sv_id) else 0))
                     for m in raw.meas)
        return [encode_rawx(dataclasses.replace(raw, meas=meas)),
                encode_nav_pvt(nav_pvt_from_position(e.position, e.epoch.gps_week, num_sv=len(e.epoch.sats)))]

    def navigation_messages(self, t0_s: float, t1_s: float) -> list[tuple[float, bytes]]:
        out: list[tuple[float, bytes]] = []
        if t0_s == 0.0 and self.ephemeris_at_start:
            self._frame_history(self._first_out_s + 1e-3, out)
        while self._next_subframe_s < t1_s:
            t_end = self._next_subframe_s
            self._next_subframe_s += SUBFRAME_S
            week, tow = self.sky.gps_time(t_end)
            sub_id = int(round(tow / SUBFRAME_S)) % 5 or 5          # subframe that just ended
            if sub_id > 3:
                continue
            frame_tow = tow - SUBFRAME_S * sub_id
            tracked = [g for t_ep, g in self._tracked_hist if t_ep <= t_end]
            for chn, prn in enumerate(sorted(tracked[-1] if tracked else ())):
                words = self._subframe_words(prn, week, frame_tow)
                if words is None:
                    continue
                out.append((t_end + 0.08, encode_sfrbx(SfrbxRaw(0, prn, 0, 0, chn, 2, tuple(words[sub_id - 1])))))
        return out

    def _frame_history(self, t_s: float, out: list) -> None:
        """The subframes 1-3 of the frame before the start (``ephemeris_at_start``)."""
        week, tow = self.sky.gps_time(0.0)
        frame_tow = math.floor(tow / FRAME_S) * FRAME_S - FRAME_S
        geo = self._tracked_hist[0][1] if self._tracked_hist else {}
        for chn, prn in enumerate(sorted(geo)):
            words = self._subframe_words(prn, week, frame_tow)
            if words is None:
                continue
            for sub in words:
                out.append((t_s, encode_sfrbx(SfrbxRaw(0, prn, 0, 0, chn, 2, tuple(sub)))))

    def _subframe_words(self, prn: int, week: int, frame_tow: float):
        key = (prn, frame_tow)
        if key not in self._words:
            eph = self.sky.ephemeris(prn, week, frame_tow)
            self._words[key] = encode_subframes(eph, frame_tow) if eph is not None else None
        return self._words[key]
