"""Ashtech start-up configuration: the ``$PASHS`` commands, each waiting for ``$PASHR,ACK``.

:func:`run_configuration` needs only ``write(bytes)`` and the reply queue the port's parser
fills (``drivers.gnss.replies``), so it runs on any transport; the daemon starts it through
the ``drivers.gnss.ashtech.configure`` hook.
"""

from __future__ import annotations

import time
from typing import Any, Callable

from drivers.gnss.ashtech.messages import AshtechReply, command
from drivers.gnss.replies import ReplyQueue, send_with_reply


def enable_commands(port: str = "A", period_s: int = 1) -> list[bytes]:
    """$PASHS commands: recording interval, then MCA, PBN and SNV output on ``port``.

    ``$PASHS,RCI`` sets the output interval of the raw messages (Z-12/G12); ``$PASHS,RAW,<msg>,
    <port>,ON`` enables one message (G12/DG14 family; DG14 manual p.185).
    """
    return [command(f"PASHS,RCI,{period_s}")] + [command(f"PASHS,RAW,{m},{port},ON") for m in ("MCA", "PBN", "SNV")]


def _reply_verdict(reply: Any) -> bool | None:
    return reply.ok if isinstance(reply, AshtechReply) else None


def run_configuration(write: Callable[[bytes], Any], replies: ReplyQueue, *, port: str = "A",
              period_s: int = 1, timeout_s: float = 1.0, retries: int = 2,
              clock: Callable[[], float] = time.monotonic) -> dict:
    """Send :func:`enable_commands`, each waiting for ``$PASHR,ACK``; status dict as ``drivers.gnss.replies``."""
    steps: list[dict] = []
    for cmd in enable_commands(port, period_s):
        name = cmd.split(b"*")[0].decode()
        result, attempts = send_with_reply(write, replies, cmd, _reply_verdict,
                                           timeout_s=timeout_s, retries=retries, clock=clock)
        steps.append({"msg": name, "result": result, "attempts": attempts})
        if result != "ack":
            return {"state": "failed", "steps": steps, "error": f"{name}: {result}"}
    return {"state": "ok", "steps": steps, "error": ""}

