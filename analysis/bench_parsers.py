"""``compass bench parsers``: throughput of the GNSS receiver parsers, after warm-up.

Rows (each the best of ``n`` passes over the same bytes, fed in 4096-byte reads as a serial
port delivers them; one thread):

* ``ubx real log`` -- ``gnss_1730.ubx`` (u-blox F9 class, 4 Hz, multi-GNSS RAWX + SFRBX +
  NAV-PVT + NMEA; 1.55 MB, 3400 UBX frames), or the excerpt in tests/data if the shared data
  is not on the machine;
* ``ubx 1 Hz stream, 12 GPS`` -- what the daemon sees from a u-blox 9 configured by
  ``drivers.gnss.ubx.config``: RAWX with 12 GPS L1 C/A signals, NAV-PVT and the LNAV subframes;
* ``ashtech 1 Hz stream, 12 GPS`` -- PBN + 12 MCA + 12 SNV per epoch (the AC12 set-up of
  ``drivers.gnss.ashtech.enable_commands``, SNV every second);
* ``lnav encode_subframes`` -- one ephemeris to its 3 x 10 words (the simulator's cost).

``value`` is MB/s of input (frames/s for the UBX/Ashtech rows are in ``frames_per_s``, the
frames that passed all checks, text sentences not included; ``epochs_per_s`` are the typed
epochs out), microseconds per call for the encoder.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from core.frames import GnssEpoch, KeplerEphemeris, ReceiverPosition, SatObservation
from drivers.gnss import ashtech, lnav, ubx
from analysis.shared_data import real_data

REAL_LOG = real_data('ubx_f9p_single_walk_rtklibexplorer', 'gnss_1730.ubx')
EXCERPT = Path(__file__).resolve().parent.parent / "tests" / "data" / "ubx_f9p_walk" / "gnss_1730_head.ubx"
SFRBX = EXCERPT.with_name("gnss_1730_gps_l1_sfrbx.ubx")
WEEK, T0 = 2381, 408600.0
READ = 4096


def _epoch(k: int) -> GnssEpoch:
    sats = tuple(SatObservation(prn=p, pseudorange_m=2.0e7 + 1000.0 * p + k, carrier_phase_cyc=1.05e8 + k,
                                doppler_hz=-1500.0 + p, cn0_dbhz=42.0, lock_time_s=float(k), pr_std_m=0.32,
                                cp_std_cyc=0.008, doppler_std_hz=0.064)
                 for p in range(1, 13))
    return GnssEpoch("a", WEEK, T0 + k, 0, sats)


def _ephemerides() -> list:
    """The real excerpt's ephemerides, through the UBX parser (the excerpt has no RAWX)."""
    return [f for f in ubx.UbxParser("a", week_hint=WEEK).feed(SFRBX.read_bytes())
            if isinstance(f, KeplerEphemeris)]


def _ubx_stream(n_epochs: int) -> bytes:
    ephs = _ephemerides()
    out = []
    for k in range(n_epochs):
        ep = _epoch(k)
        out.append(ubx.encode_rawx(ubx.rawx_from_epoch(ep)))
        out.append(ubx.encode_nav_pvt(ubx.nav_pvt_from_position(
            ReceiverPosition("a", ep.tow_s, (-1.288e6, -4.72e6, 4.08e6)), WEEK)))
        if k % 6 == 5:                  # one subframe per tracked satellite every 6 s
            sub = (k // 6) % 5
            if sub < 3:
                frame_tow = T0 + k - (T0 + k) % 30
                for prn in range(1, 13):
                    eph = ephs[prn % len(ephs)]
                    words = lnav.encode_subframes(eph, frame_tow)[sub]
                    out.append(ubx.encode_sfrbx(ubx.SfrbxRaw(0, prn, 0, 0, prn, 2, tuple(words))))
    return b"".join(out)


def _ashtech_stream(n_epochs: int) -> bytes:
    ephs = _ephemerides()
    out = []
    for k in range(n_epochs):
        ep = _epoch(k)
        out.append(ashtech.encode_pbn(ashtech.pbn_from_position(
            ReceiverPosition("a", ep.tow_s, (-1.288e6, -4.72e6, 4.08e6)))))
        out += [ashtech.encode_mca(r) for r in ashtech.mca_records_from_epoch(ep)]
        out += [ashtech.encode_snv(ashtech.snv_from_ephemeris(dataclasses.replace(ephs[p % len(ephs)], prn=p),
                                                               ep.tow_s))
                for p in range(1, 13)]
    return b"".join(out)


def _throughput(make, data: bytes, passes: int) -> dict:
    best = float("inf")
    n_epochs, p = 0, None
    for _ in range(passes):
        p = make()
        t = time.perf_counter()
        frames = []
        for k in range(0, len(data), READ):
            frames += p.feed(data[k:k + READ])
        best = min(best, time.perf_counter() - t)
        n_epochs = sum(isinstance(f, GnssEpoch) for f in frames)
    c = p.counters          # the Ashtech parser counts text sentences among its frames
    n_frames = c["frames"] - (c["nmea"] + c["acks"] + c["naks"] if isinstance(p, ashtech.AshtechParser) else 0)
    return {"value": len(data) / best / 1e6, "unit": "MB/s", "frames_per_s": n_frames / best,
            "epochs_per_s": n_epochs / best, "bytes": len(data), "n": passes}


def run(quick: bool = False) -> list[dict]:
    passes = 1 if quick else 5
    real = REAL_LOG.read_bytes() if REAL_LOG.exists() else EXCERPT.read_bytes() * 60
    rows = [{"name": "ubx real log" + ("" if REAL_LOG.exists() else " (excerpt x60)"),
             **_throughput(lambda: ubx.parser("a"), real, passes)}]
    n = 60 if quick else 600
    rows.append({"name": "ubx 1 Hz stream, 12 GPS", **_throughput(lambda: ubx.parser("a"), _ubx_stream(n), passes)})
    rows.append({"name": "ashtech 1 Hz stream, 12 GPS",
                 **_throughput(lambda: ashtech.AshtechParser("a", WEEK), _ashtech_stream(n), passes)})
    eph = _ephemerides()[0]
    reps = 200 if quick else 2000
    lnav.encode_subframes(eph, T0)
    t = time.perf_counter()
    for _ in range(reps):
        lnav.encode_subframes(eph, T0)
    rows.append({"name": "lnav encode_subframes", "value": (time.perf_counter() - t) / reps * 1e6,
                 "unit": "us", "n": reps})
    return rows
