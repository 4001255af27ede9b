"""The one recorder: a run as one MCAP file of JSON-schema channels (docs/recording.md).

    with Recorder("run.mcap", {"link": url, "planner": "ptp", ...}) as rec:
        rec.attach("rig.toml", rig_text.encode(), "application/toml")
        rec.plan(profile, start_ns)
        ... per cycle: rec.setpoint(ns, ...), rec.feedback(ns, ...), rec.timing(ns, ...)
        rec.event(ns, "fault", "hoist inverter fault 7", level="error", t_s=3.2)

Crash tolerance: run metadata and attachments are written outside chunks at once; messages go
into chunks that are closed about once a second (or every `flush_max_messages`, whichever comes
first) and then compressed and handed to the OS by the writer's thread, so a run killed with
SIGKILL loses at most the last second (`logs.reader` recovers the rest). `finish()` (in
`__exit__`, also on an exception) writes the summary and footer that make the file complete.
Call a Recorder from one thread (the runner's cycle); the file format is in `logs.mcap_writer`.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import time
from pathlib import Path
from typing import Any

from logs.mcap_writer import McapWriter
from logs.schemas import LEVELS, SCHEMAS, encode, sanitise, timestamp
from planner.errors import UserError

log = logging.getLogger(__name__)

PROFILE = "shovel-hil"


class RecorderError(UserError, OSError):
    """The recording file cannot be written (the message names the file)."""


class Recorder:
    """Writes one run to `path`. `metadata` (str -> str) is stored as the MCAP metadata `run`."""

    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None, flush_interval_s: float = 1.0,
                 flush_max_messages: int = 1000, live=None):
        self.path = Path(path)
        # A `logs.live.LiveView` (or anything with log(topic, data, log_time_ns)) that gets every
        # message as written, for a viewer watching the run as it happens.
        self._live = live
        self.flush_interval_s = float(flush_interval_s)
        # Bounds the chunk (and the data a crash can lose) at fast cycles: at 1 ms, 3000
        # messages a second, a chunk is closed every third of a second.
        self.flush_max_messages = int(flush_max_messages)
        with self._writing():
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: io.BufferedWriter = open(self.path, "wb")  # noqa: SIM115 - closed in finish()
        try:
            with self._writing():
                self._writer = McapWriter(self._file, profile=PROFILE, library="shovel-hil logs.recorder")
                self._channels: dict[str, int] = {}
                self._sequence: dict[str, int] = {}
                for topic, schema in SCHEMAS.items():
                    sid = self._writer.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
                    self._channels[topic] = self._writer.register_channel(topic, "json", sid)
                    self._sequence[topic] = 0
                self._writer.add_metadata("run", {str(k): str(v) for k, v in (metadata or {}).items()})
                # Schemas, channels and the run metadata reach the disk before the first cycle.
                self._file.flush()
        except BaseException:
            self._file.close()
            raise
        self._finished = False
        self._interrupted_logged = False
        # The plan's samples lie in the run's future when it is handed over; they wait here and
        # are written as the run's clock passes them, so the file's log times never go back
        # (streaming readers and live viewers play it in order).
        self._plan_pending: list[tuple[int, bytes]] = []
        self._plan_next = 0
        self._plan_next_ns: int | None = None
        self._last_ns = 0
        self._flushed_at = 0
        self.messages_written = 0
        self.flushes = 0
        self._last_flush = time.monotonic()

    @contextlib.contextmanager
    def _writing(self):
        """A failed write (disk full, file system gone; also from the writer's thread) is a
        RecorderError naming the file, not a traceback."""
        try:
            yield
        except OSError as exc:
            if isinstance(exc, RecorderError):
                raise
            raise RecorderError(f"{self.path}: cannot write recording: {exc}") from exc

    # -- context manager -------------------------------------------------------------------
    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is not None and not self._finished and not self._interrupted_logged:
                # Say in the file why it ends early; the runner may already have said so.
                self.event(time.time_ns(), "interrupted", f"recording closed by {exc_type.__name__}: {exc}", level="error")
        finally:
            self.finish()

    # -- writing ---------------------------------------------------------------------------
    def attach(self, name: str, data: bytes, media_type: str) -> None:
        """Store a file (the rig TOML, the scenario, the plan) in the recording."""
        now = time.time_ns()
        with self._writing():
            self._writer.add_attachment(create_time=now, log_time=now, name=name, media_type=media_type,
                                        data=bytes(data))

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        """A further MCAP metadata record (values are written as strings)."""
        with self._writing():
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def plan(self, profile, start_ns: int, attach: bool = True) -> None:
        """The planned reference: one `/plan` message per sample of `profile` (a
        `planner.profile.SetpointProfile`) at log time `start_ns` + t_s, each written when the
        recording's clock reaches it (the rest at `finish()`), so messages stay in time order;
        its meta as the metadata `plan` at once; with `attach`, the profile itself as the
        attachment `setpoints.csv` at once (a run cut off early still holds its whole plan)."""
        cols = {name: profile.columns[name] for name in profile.columns}
        t = cols.pop("time_s")
        names = list(cols)
        rows = zip(*(cols[n].tolist() for n in names))
        start_ns = int(start_ns)
        pending = []
        for t_s, row in zip(t.tolist(), rows):
            ns = start_ns + round(t_s * 1e9)
            msg = {"timestamp": timestamp(ns), "t_s": t_s}
            msg.update(zip(names, row))
            pending.append((ns, encode(msg)))
        pending.sort(key=lambda item: item[0])
        self._plan_pending, self._plan_next = pending, 0
        self._plan_next_ns = pending[0][0] if pending else None
        meta = {"cycle_s": profile.cycle_s, "samples": len(profile), **sanitise(dict(profile.meta))}
        self.add_metadata("plan", {k: json.dumps(v) if isinstance(v, (dict, list)) else v for k, v in meta.items()})
        if attach:
            self.attach("setpoints.csv", profile_csv(profile), "text/csv")
        self._write_plan_until(max(start_ns, self._last_ns))
        self.flush()

    def _write_plan_until(self, until_ns: int) -> None:
        """Write the waiting plan samples whose log time is at most `until_ns`."""
        pending, i, n = self._plan_pending, self._plan_next, len(self._plan_pending)
        channel, seq = self._channels["/plan"], self._sequence["/plan"]
        while i < n and pending[i][0] <= until_ns:
            t_ns, data = pending[i]
            seq += 1
            ns = max(t_ns, self._last_ns)
            self._writer.add_message(channel, ns, data, seq)
            if self._live is not None:
                self._live.log("/plan", data, ns)
            self._last_ns = ns
            self.messages_written += 1
            i += 1
        self._sequence["/plan"], self._plan_next = seq, i
        self._plan_next_ns = pending[i][0] if i < n else None

    def setpoint(self, log_time_ns: int, **fields) -> None:
        """One `/setpoint` message: cycle, t_s, hoist/crowd_setpoint_mA, control_word, heartbeat."""
        fields["timestamp"] = timestamp(log_time_ns)
        self._add(self._channels["/setpoint"], "/setpoint", log_time_ns, fields)

    def feedback(self, log_time_ns: int, **fields) -> None:
        """One `/feedback` message: cycle, t_s, speeds, forces, status_word, fault_code,
        heartbeat_echo, cycle_counter, extra {name: number}."""
        fields["timestamp"] = timestamp(log_time_ns)
        fields.setdefault("extra", {})
        self._add(self._channels["/feedback"], "/feedback", log_time_ns, fields)

    def timing(self, log_time_ns: int, **fields) -> None:
        """One `/timing` message: cycle, scheduled_s, lateness_s, write_rtt_s, read_rtt_s,
        work_s, overrun."""
        fields["timestamp"] = timestamp(log_time_ns)
        self._add(self._channels["/timing"], "/timing", log_time_ns, fields)

    def event(self, log_time_ns: int, kind: str, message: str, level: str = "info", t_s: float | None = None) -> None:
        """One `/events` message (start, enabled, stop, fault, watchdog, link_lost, interrupted,
        finished, ...). Events are flushed at once: they are what a post-mortem looks for."""
        if level not in LEVELS:
            raise ValueError(f"event level must be one of {', '.join(LEVELS)}, got {level!r}")
        if kind == "interrupted":
            self._interrupted_logged = True
        msg = {"timestamp": timestamp(log_time_ns), "t_s": t_s, "level": level, "kind": str(kind), "message": str(message)}
        self._add(self._channels["/events"], "/events", log_time_ns, msg)
        self.flush()

    def _add(self, channel: int, topic: str, log_time_ns: int, msg: dict) -> None:
        if self._finished:
            raise RecorderError(f"{self.path}: recording already finished")
        ns = int(log_time_ns)
        if self._plan_next_ns is not None and self._plan_next_ns <= ns:
            self._write_plan_until(ns)
        # Log times never go back: a message stamped before the last one written (an event
        # from another clock) keeps its own time in its `timestamp` field.
        ns = max(ns, self._last_ns)
        self._last_ns = ns
        seq = self._sequence[topic] = self._sequence[topic] + 1
        data = encode(msg)
        self._writer.add_message(channel, ns, data, seq)
        if self._live is not None:
            self._live.log(topic, data, ns)
        self.messages_written += 1
        if (self.messages_written - self._flushed_at >= self.flush_max_messages
                or time.monotonic() - self._last_flush >= self.flush_interval_s):
            self.flush()

    @property
    def flushed_messages(self) -> int:
        """Messages written to the file and handed to the OS (they survive a killed process)."""
        return self._writer.messages_on_disk

    def flush(self) -> None:
        """Close the open chunk; the writer's thread compresses it and hands it to the OS."""
        if self._finished:
            return
        with self._writing():
            self._writer.flush()
        self.flushes += 1
        self._flushed_at = self.messages_written
        self._last_flush = time.monotonic()

    def finish(self) -> None:
        """Write the summary and footer and close the file. Safe to call twice."""
        if self._finished:
            return
        self._finished = True
        with self._writing():
            try:
                if self._plan_next_ns is not None:  # the plan beyond the last cycle
                    self._write_plan_until(self._plan_pending[-1][0])
                self._writer.finish()
            finally:
                self._file.close()  # its own flush may fail too on a full disk
        log.info("recorded %d messages to %s", self.messages_written, self.path)


def profile_csv(profile) -> bytes:
    """The profile in the `setpoints.csv` layout, as attached by `Recorder.plan` (the profile
    writes files only)."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        return profile.write_csv(Path(tmp) / "setpoints.csv").read_bytes()
