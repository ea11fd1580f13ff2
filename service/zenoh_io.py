"""zenoh session configuration and the daemon's publishers.

The session is configured explicitly, never from zenoh's defaults (which listen on all
interfaces and scout by multicast): peer or client mode from the configuration, multicast
scouting and gossip off, shared memory off, listen and connect only on the configured endpoints
(``tcp/127.0.0.1:<port>`` by default; ``service.config`` refuses others unless
``allow_non_loopback``). Keys and payloads (``service.payloads``): docs/protocol.md.
"""

from __future__ import annotations

import json

import zenoh

from service.config import ZenohConfig
from service.payloads import to_json


def key(device_id: str, stream: str) -> str:
    return f"compass/{device_id}/{stream}"


def session_config(mode: str = "peer", listen: list[str] | None = None,
                   connect: list[str] | None = None) -> zenoh.Config:
    cfg = {"mode": mode,
           "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
           "listen": {"endpoints": list(listen or [])},
           "connect": {"endpoints": list(connect or [])},
           # payloads are small JSON texts: no shared-memory segment (16 MB mapped per process once
           # a local peer negotiates it, half of it locked: measured in the daemon's smaps)
           "transport": {"shared_memory": {"enabled": False}}}
    conf = zenoh.Config.from_json5(json.dumps(cfg))
    if conf.get_json("scouting/multicast/enabled") != "false":     # never trust a default here
        raise RuntimeError("zenoh config: multicast scouting could not be disabled")
    return conf


def daemon_session(z: ZenohConfig) -> zenoh.Session:
    """The daemon's session: listens on the configured endpoints."""
    return zenoh.open(session_config(z.mode, z.listen, z.connect))


def client_session(z: ZenohConfig, endpoints: list[str] | None = None) -> zenoh.Session:
    """A session for tools (listen, demo, tests) that connects to the daemon and listens nowhere."""
    return zenoh.open(session_config("peer", [], endpoints or (z.connect or z.listen)))


class Publishers:
    def __init__(self, session: zenoh.Session, device_id: str):
        enc = zenoh.Encoding.APPLICATION_JSON
        self._attitude = session.declare_publisher(key(device_id, "attitude"), encoding=enc)
        self._status = session.declare_publisher(key(device_id, "status"), encoding=enc)

    def attitude(self, payload_json: str) -> None:
        self._attitude.put(payload_json)

    def status(self, payload: dict) -> None:
        self._status.put(to_json(payload))

    def close(self) -> None:
        self._attitude.undeclare()
        self._status.undeclare()
