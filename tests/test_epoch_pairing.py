"""Pairing of the two receivers' epochs in the GNSS front end (core.gnss.engine.GnssFrontEnd).

The pattern that lost epochs in the daemon: a stalled simulator (a real recording played at
20x on a loaded host) delivered seven epochs of receiver a in one read, then b's seven; with a
3 s bound in GPS time the oldest three of a's were dropped before b's arrived. An epoch now
waits until the other receiver's stream has passed it."""

from __future__ import annotations

from core.frames import GnssEpoch
from core.gnss.engine import GnssFrontEnd

WEEK = 2300
T0 = 116440.0


def _ep(rid: str, t: float, offset_s: float = 0.0) -> GnssEpoch:
    return GnssEpoch(rid, WEEK, t + offset_s, 0)


def _pairs(front, frames) -> list[float]:
    """The master epoch times of the pairs the front end puts out for ``frames``."""
    out = []
    for f in frames:
        out += [round(ea.tow_s, 4) for ea, _, _ in front.on_frame(f)]
    return out


def test_a_burst_longer_than_seconds_of_gps_time_is_still_paired():
    front = GnssFrontEnd()
    b_lag = 0.0005                                         # the real pair: b samples 0.5 ms later
    frames = [_ep("a", T0 + k) for k in range(7)] + [_ep("b", T0 + k, b_lag) for k in range(7)]
    pairs = _pairs(front, frames)
    assert pairs == [T0 + k for k in range(7)]
    assert front.counters["paired"] == 7 and front.counters["unpaired"] == 0
    # every epoch matched with its own partner, whichever receiver's burst came first
    frames = [_ep("b", T0 + 10 + k, b_lag) for k in range(5)] + [_ep("a", T0 + 10 + k) for k in range(5)]
    assert _pairs(front, frames) == [T0 + 10 + k for k in range(5)]
    assert front.counters["unpaired"] == 0 and not any(front._pending.values())


def test_an_epoch_missing_on_one_receiver_is_counted_once_the_other_passes_it():
    front = GnssFrontEnd()
    # b has no epoch at T0 + 1; a none at T0 + 3
    seq = [("a", 0), ("b", 0), ("a", 1), ("a", 2), ("b", 2), ("b", 3), ("b", 4), ("a", 4)]
    pairs = _pairs(front, [_ep(r, T0 + k) for r, k in seq])
    assert pairs == [T0, T0 + 2, T0 + 4]
    assert front.counters == {**front.counters, "paired": 3, "unpaired": 2, "epochs_a": 4, "epochs_b": 4}
    assert not any(front._pending.values())
    # an epoch older than what the other receiver already delivered cannot be paired: not kept
    assert _pairs(front, [_ep("a", T0 + 3)]) == [] and front.counters["unpaired"] == 3
    assert not front._pending["a"]


def test_a_silent_receiver_holds_at_most_max_pending_epochs():
    front = GnssFrontEnd(max_pending=4)
    assert _pairs(front, [_ep("a", T0 + k) for k in range(10)]) == []
    assert len(front._pending["a"]) == 4 and front.counters["unpaired"] == 6
    # b comes back: the held epochs it has passed go, its own epoch pairs with a's newest
    assert _pairs(front, [_ep("b", T0 + 9)]) == [T0 + 9]
    assert front.counters["unpaired"] == 9 and not any(front._pending.values())
