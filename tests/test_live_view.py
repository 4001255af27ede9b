"""`hil run --live`: a Foxglove WebSocket client connected to the live view receives the run's
/feedback (and /plan) messages while the run goes, with the recording's schemas and log times."""

from __future__ import annotations

import asyncio
import json
import struct
import threading
import time
from dataclasses import replace

import pytest
import websockets

from hil.scenario import load_scenario
from hil.session import run_session
from logs.live import LiveView, LiveViewError
from logs.reader import read_recording
from logs.schemas import SCHEMAS


class Viewer(threading.Thread):
    """A minimal Foxglove WebSocket viewer: subscribes to `topics` and keeps what arrives."""

    def __init__(self, port: int, topics: tuple[str, ...]):
        super().__init__(daemon=True)
        self.port, self.topics = port, topics
        self.advertised: dict[str, dict] = {}
        self.received: dict[str, list[tuple[int, dict]]] = {t: [] for t in topics}
        self.subscribed = threading.Event()
        self.stop = threading.Event()
        self.error: BaseException | None = None
        self.arrivals: list[float] = []  # monotonic time of each message's arrival

    def run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc
            self.subscribed.set()

    async def _main(self) -> None:
        async with websockets.connect(f"ws://127.0.0.1:{self.port}",
                                      subprotocols=["foxglove.websocket.v1", "foxglove.sdk.v1"]) as ws:
            by_id = {}
            while set(self.topics) - set(self.advertised):
                msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
                if msg.get("op") == "advertise":
                    for ch in msg["channels"]:
                        self.advertised[ch["topic"]] = ch
            subs = []
            for i, topic in enumerate(self.topics, start=1):
                subs.append({"id": i, "channelId": self.advertised[topic]["id"]})
                by_id[i] = topic
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            self.subscribed.set()
            while not self.stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                if isinstance(frame, bytes) and frame[0] == 0x01:
                    sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                    self.received[by_id[sub_id]].append((log_time, json.loads(frame[13:])))
                    self.arrivals.append(time.monotonic())


def test_a_viewer_receives_the_run_while_it_happens(tmp_path):
    scenario = replace(load_scenario(None), realtime=True, duration_s=1.5)
    with LiveView(0) as live:
        viewer = Viewer(live.port, ("/feedback", "/plan", "/events"))
        viewer.start()
        assert viewer.subscribed.wait(15) and viewer.error is None, viewer.error
        # The channels are advertised with the recording's own schemas.
        ch = viewer.advertised["/feedback"]
        assert ch["encoding"] == "json" and ch["schemaName"] == SCHEMAS["/feedback"]["title"]
        assert json.loads(ch["schema"]) == SCHEMAS["/feedback"]
        result = run_session(scenario, tmp_path, progress=False, live=live)
        run_ended = time.monotonic()
        viewer.stop.set()
        viewer.join(10)
    assert viewer.error is None, viewer.error
    fb = viewer.received["/feedback"]
    rec = read_recording(result.recording)
    assert len(fb) >= 0.9 * rec.count("/feedback") > 100  # (the SDK may drop under load; here it should not)
    times = [t for t, _ in fb]
    assert times == sorted(times)
    # The same messages as in the recording: same log times, same values.
    by_cycle = {int(m["cycle"]): (t, m) for t, m in fb}
    for i in range(0, rec.count("/feedback"), 37):
        k = int(rec.feedback["cycle"][i])
        if k in by_cycle:
            t, m = by_cycle[k]
            assert t == int(rec.feedback["log_time_ns"][i])
            assert m["hoist_speed_rpm"] == pytest.approx(rec.feedback["hoist_speed_rpm"][i])
    # Live, not replayed at the end: most messages arrived while the 1.5 s run was still going
    # (the report after the run takes a while too, so the margin is generous).
    assert sorted(viewer.arrivals)[len(viewer.arrivals) // 2] < run_ended - 0.5
    assert viewer.received["/plan"] and [m["kind"] for _, m in viewer.received["/events"]][-1] == "finished"


def test_a_port_in_use_is_an_error_naming_it():
    with LiveView(0) as live:
        with pytest.raises(LiveViewError, match=f"127.0.0.1:{live.port}"):
            LiveView(live.port)
