"""Device drivers: pure parsers and encoders per protocol, plus thin transport threads.

A parser takes bytes and returns typed frames (``core.frames``) with no I/O and no clock; a
transport reads a port, stamps each read with ``time.monotonic_ns()`` and feeds the parser.

Families, each with one table of its devices: :mod:`drivers.gnss` (receiver types,
``RECEIVERS``) and :mod:`drivers.imu` (sensor chips, ``CHIPS``). Shared: :mod:`drivers.parser`
(the parser interface), :mod:`drivers.transport` (serial reader threads),
:mod:`drivers.recording` (the raw recorder).
"""
