"""The run as it happens, in Foxglove: a WebSocket server (foxglove-sdk) fed by the recorder.

    hil run --live            # ws://127.0.0.1:8765: Foxglove -> Open connection -> Foxglove WebSocket
    hil run --live 9000       # another port
    hil demo --live

Same channels, schemas and JSON messages as the recording (`/plan`, `/setpoint`, `/feedback`,
`/timing`, `/events`), same log times, so `docs/foxglove-layout.json` works live and on the file.
The recorder hands each message's encoded bytes to `LiveView.log` after it has written them to
the file: nothing is serialised twice, and a channel nobody subscribes to costs one check
(`has_sinks`). The SDK queues a bounded backlog per viewer (`backlog` messages) in its own
threads and drops the oldest when a viewer falls behind, so a slow viewer loses messages, never
the cycle its time. Binds 127.0.0.1 unless told otherwise: anyone who can reach the port sees the
run (the viewer is read-only: no services, parameters or client publishing are offered).
"""

from __future__ import annotations

import json
import logging

from logs.schemas import SCHEMAS
from planner.errors import UserError

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765


class LiveViewError(UserError, OSError):
    """The live view's server cannot start (the message names the address)."""


class LiveView:
    """A Foxglove WebSocket server with the recording's channels. `port` 0 picks a free one
    (read `.port`). Close it with `close()` or a `with` block."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", backlog: int = 1024,
                 name: str = "shovel-hil"):
        import foxglove

        if host not in ("127.0.0.1", "localhost", "::1"):
            log.warning("live view on %s:%s: every host that reaches this address sees the run", host, port)
        self._context = foxglove.Context()  # its own: two live views in one process do not mix
        try:
            self._server = foxglove.start_server(name=name, host=host, port=int(port), context=self._context,
                                                 message_backlog_size=int(backlog))
        except RuntimeError as exc:
            raise LiveViewError(f"live view: cannot listen on {host}:{port}: {exc}") from None
        self.host = host
        self._channels = {
            topic: foxglove.Channel(topic, schema=foxglove.Schema(name=schema["title"], encoding="jsonschema",
                                                                  data=json.dumps(schema).encode()),
                                    message_encoding="json", context=self._context)
            for topic, schema in SCHEMAS.items()
        }
        self.messages_sent = 0
        log.info("live view on ws://%s:%d", host, self.port)

    @property
    def port(self) -> int:
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def log(self, topic: str, data: bytes, log_time_ns: int) -> None:
        """Send one message already encoded for the recording; nothing when no viewer listens."""
        ch = self._channels.get(topic)
        if ch is not None and ch.has_sinks():
            ch.log(data, log_time=int(log_time_ns))
            self.messages_sent += 1

    def close(self) -> None:
        server, self._server = getattr(self, "_server", None), None
        if server is not None:
            server.stop()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
