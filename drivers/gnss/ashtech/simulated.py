"""A simulated Ashtech / Magellan receiver (``drivers.gnss.simulated`` says what it is given).

On the wire: each epoch PBN and one MCA per tracked GPS satellite; an SNV per tracked GPS
satellite when it is first tracked and every 30 s after (the AC12 is a GPS L1 C/A receiver: the
other systems of a scenario are not on its wire). ``$PASHS`` commands are answered with
``$PASHR,ACK``.
"""

from __future__ import annotations

import math
import dataclasses
from dataclasses import dataclass

from drivers.gnss.ashtech.messages import (encode_mca, encode_pbn, encode_snv, mca_records_from_epoch,
                                           pbn_from_position, reply_bytes, snv_from_ephemeris)
from drivers.gnss.simulated import SimulatedEpoch, Sky

SNV_PERIOD_S = 30.0


@dataclass(frozen=True)
class SimulatedOptions:
    """The Ashtech keys of a scenario's ``[gnss.x]`` (``type = "ashtech"``): none."""


class SimulatedReceiver:
    """The simulated Ashtech receiver of one port (see the module docstring)."""

    def __init__(self, options: SimulatedOptions, sky: Sky, ephemeris_at_start: bool):
        self.sky = sky                            # SNV is sent at once anyway: ephemeris_at_start changes nothing
        self._lines = bytearray()
        self._tracked: dict[int, tuple[float, float]] = {}
        self._snv_next: dict[int, float] = {}     # prn -> scenario time of its next SNV

    def answer(self, data: bytes, now_s: float) -> list[bytes]:
        buf = self._lines
        buf += data
        out = []
        while b"\n" in buf:
            line, _, rest = bytes(buf).partition(b"\n")
            buf[:] = rest
            if line.startswith(b"$PASHS"):
                out.append(reply_bytes(True))
        return out

    def epoch_messages(self, e: SimulatedEpoch) -> list[bytes]:
        gps = {int(sv[1:]): v for sv, v in e.el_az_deg.items() if sv[0] == "G"}
        for prn in gps:                          # a newly tracked satellite's SNV comes at once
            self._snv_next.setdefault(prn, e.t_tag_s)
        self._tracked = gps
        epoch = e.epoch
        if any(s.system != "G" for s in epoch.sats):
            epoch = dataclasses.replace(epoch, sats=tuple(s for s in epoch.sats if s.system == "G"))
        return [encode_pbn(pbn_from_position(e.position))] + \
            [encode_mca(m) for m in mca_records_from_epoch(epoch, gps)]

    def navigation_messages(self, t0_s: float, t1_s: float) -> list[tuple[float, bytes]]:
        out = []
        for prn in sorted(self._tracked):
            t_due = self._snv_next[prn]
            while t_due < t1_s:
                week, tow = self.sky.gps_time(t_due)
                eph = self.sky.ephemeris(f"G{prn:02d}", week, tow)
                if eph is not None:
                    out.append((t_due, encode_snv(snv_from_ephemeris(eph, math.floor(tow)))))
                t_due += SNV_PERIOD_S
            self._snv_next[prn] = t_due
        return out
