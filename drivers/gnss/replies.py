"""Receiver configuration at start-up: the reply queue, send-and-wait with retries, and the
configuration thread behind every driver's ``configure`` hook.

The daemon finds a receiver type's driver module through ``drivers.gnss.RECEIVERS``
(``"ubx"`` -> ``drivers.gnss.ubx``, ``"ashtech"`` -> ``drivers.gnss.ashtech``). Each module provides

* ``parser(receiver_id)`` -> its incremental parser (``drivers.parser.FrameParser``);
* ``configure(reader)``, the ``SerialReader`` on-open hook: it calls :func:`start_configuration`,
  which runs the module's ``run_configuration(write, replies, **options) -> dict`` in a thread
  of its own (the reader thread must go on reading to deliver the replies) and returns at once.

While a configuration runs, the parser hands its command replies (``UbxAck``,
``AshtechReply``) to the :class:`ReplyQueue` in ``parser.replies`` instead of returning them
as frames. The outcome goes into the parser's counters, which the daemon's status shows per
port: ``config_runs``, ``config_ok`` (1 when the latest run succeeded), ``config_failed``
(failed runs), ``config_acks`` / ``config_naks`` / ``config_timeouts`` (per command), next to
the parser's ``epochs``, ``ephemerides``, ``positions`` and error counters; the full result of
the latest run (steps, error text) is ``parser.config_status``.

A ``run_configuration`` returns a dict with ``state`` (``"ok"`` or ``"failed"``), ``steps``
(one per command: ``msg``, ``result`` in ``ack``/``nak``/``timeout``, ``attempts``) and
``error``; it needs only ``write(bytes)`` and the reply queue, so it runs on any transport.
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Any, Callable


class ReplyQueue:
    """Command replies handed from the reader thread to a configuration routine.

    Bounded: when nobody is waiting and it fills up, the oldest reply is dropped (counted).
    """

    def __init__(self, maxsize: int = 64):
        self._q: queue.Queue = queue.Queue(maxsize)
        self.dropped = 0

    def put(self, frame: Any) -> None:
        while True:
            try:
                self._q.put_nowait(frame)
                return
            except queue.Full:
                try:
                    self._q.get_nowait()
                    self.dropped += 1
                except queue.Empty:
                    pass

    def get(self, timeout_s: float) -> Any | None:
        """The next reply, or None after ``timeout_s`` without one."""
        try:
            return self._q.get(timeout=max(0.0, timeout_s))
        except queue.Empty:
            return None

    def clear(self) -> None:
        while True:
            try:
                self._q.get_nowait()
            except queue.Empty:
                return


def send_with_reply(write: Callable[[bytes], Any], replies: ReplyQueue, command: bytes,
                    verdict: Callable[[Any], bool | None], *, timeout_s: float, retries: int,
                    clock: Callable[[], float] = time.monotonic) -> tuple[str, int]:
    """Send ``command`` and wait for its reply, resending up to ``retries`` times on silence.

    ``verdict(reply)`` is True for an acknowledgement of this command, False for a refusal and
    None for a reply that belongs to something else (ignored). Returns ``(result, attempts)``
    with result ``"ack"``, ``"nak"`` (not retried: the receiver understood and refused) or
    ``"timeout"``. Exceptions of ``write`` (port closed) propagate.
    """
    for attempt in range(1, retries + 2):
        write(command)
        deadline = clock() + timeout_s
        while True:
            remaining = deadline - clock()
            if remaining <= 0.0:
                break
            reply = replies.get(remaining)
            if reply is None:
                break
            v = verdict(reply)
            if v is not None:
                return ("ack" if v else "nak"), attempt
    return "timeout", retries + 1


CONFIG_COUNTERS = ("config_runs", "config_ok", "config_failed", "config_acks", "config_naks",
                   "config_timeouts")


def start_configuration(reader, routine: Callable[..., dict], **options) -> threading.Thread | None:
    """Run ``routine(reader.write, replies, **options)`` in a thread (see the module docstring).

    Does nothing while an earlier configuration of the same parser is still running.
    """
    parser = reader.parser
    t = getattr(parser, "config_thread", None)
    if t is not None and t.is_alive():
        return None
    replies = ReplyQueue()
    parser.replies = replies
    counters = parser.counters
    counters["config_runs"] += 1
    parser.config_status = {"state": "running"}

    def run():
        try:
            status = routine(reader.write, replies, **options)
        except Exception as e:           # port closed mid-way, or a bug: report, never die
            status = {"state": "failed", "steps": [], "error": f"{type(e).__name__}: {e}"}
        finally:
            parser.replies = None
        for step in status.get("steps", ()):
            key = {"ack": "config_acks", "nak": "config_naks", "timeout": "config_timeouts"}[step["result"]]
            counters[key] += 1
        counters["config_ok"] = 1 if status["state"] == "ok" else 0
        if status["state"] != "ok":
            counters["config_failed"] += 1
        parser.config_status = status

    t = threading.Thread(target=run, name=f"configure-{getattr(reader, 'port_name', '?')}", daemon=True)
    t.start()
    parser.config_thread = t
    return t
