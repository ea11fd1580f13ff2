"""Ashtech / Magellan receivers (AC12, G12/DG14 family): the driver of receiver type ``ashtech``.

Binary raw data ``$PASHR,MCA`` (one satellite's measurements), ``PBN`` (position) and ``SNV``
(ephemeris), configured with ``$PASHS`` commands. Facts: ../shared/reference/device-formats.md
section 2; no AC12 manual was found, the layouts are the G12/DG14 family's.

=============  =====================================================================================
module         what
=============  =====================================================================================
``messages``   layouts, raw records, checksums, exact encoders, records <-> ``core.frames``
``parser``     :class:`AshtechParser`: bytes -> ``GnssEpoch``, ``KeplerEphemeris``, ``ReceiverPosition``
``config``     the ``$PASHS`` start-up commands and their acknowledgements
``simulated``  the simulated receiver (``drivers.gnss.simulated``)
=============  =====================================================================================

The driver interface (``drivers.gnss``): :class:`Options`, :func:`parser`, :func:`configure`,
``SimulatedOptions``, ``SimulatedReceiver``.
"""

from __future__ import annotations

from dataclasses import dataclass

from core.params import check
from drivers.gnss.ashtech.config import enable_commands, run_configuration
from drivers.gnss.ashtech.messages import (CRLF, HEADER, HEADER_LEN, LENGTHS, MCA_LEN, PBN_LEN, SNV_LEN,
                                           AshtechReply, McaRecord, PbnRaw, SnvRaw, command, decode,
                                           encode_mca, encode_pbn, encode_snv, ephemeris_from_snv,
                                           mca_records_from_epoch, pbn_from_position, reply_bytes, seq_tag,
                                           snv_from_ephemeris, word_sum16, xor8)
from drivers.gnss.ashtech.parser import MAX_UNTIMED_EPOCHS, AshtechParser
from drivers.gnss.ashtech.simulated import SimulatedOptions, SimulatedReceiver
from drivers.gnss.replies import start_configuration

__all__ = [
    "CRLF", "HEADER", "HEADER_LEN", "LENGTHS", "MAX_UNTIMED_EPOCHS", "MCA_LEN", "PBN_LEN", "SNV_LEN",
    "AshtechParser", "AshtechReply", "McaRecord", "Options", "PbnRaw", "SimulatedOptions",
    "SimulatedReceiver", "SnvRaw", "command", "configure", "decode", "enable_commands", "encode_mca",
    "encode_pbn", "encode_snv", "ephemeris_from_snv", "mca_records_from_epoch", "parser",
    "pbn_from_position", "reply_bytes", "run_configuration", "seq_tag", "snv_from_ephemeris",
    "word_sum16", "xor8",
]


@dataclass(frozen=True)
class Options:
    """The Ashtech keys of a daemon ``[gnss.x]`` table (``type = "ashtech"``)."""

    ashtech_port: str = "A"         # the receiver port letter the stream comes out of

    def __post_init__(self):
        check(len(self.ashtech_port) == 1 and self.ashtech_port.isalpha() and self.ashtech_port.isupper(),
              "ashtech_port", "one upper-case port letter (A, B, ...)")

    def configure_options(self) -> dict:
        """This type's keyword options of :func:`configure` (timeout and retries come from the table)."""
        return {"port": self.ashtech_port}


def parser(receiver_id: str) -> AshtechParser:
    return AshtechParser(receiver_id)


def configure(reader, **options) -> None:
    """On-open hook: send the $PASHS commands (:func:`run_configuration`) without blocking the reader.

    ``options`` go to :func:`run_configuration`: ``port`` (the receiver's port letter the
    stream comes out of, default "A"), ``period_s``, ``timeout_s``, ``retries``. Bind them with
    ``functools.partial(configure, port="B")``.
    """
    start_configuration(reader, run_configuration, **options)
