"""A live Foxglove server (Foxglove's own SDK, ``foxglove-sdk``): the decoded topics the MCAP log
holds, as the loop publishes them, so the Foxglove app can connect to the cart while it measures.

Topics, schemas and message bodies are the log's own (``/samples/force``, ``/samples/position``,
``/plot``, ``/peaks``, ``/result``, ``/calibration``, ``/rejection``, ``/control``, ``/gap``: JSON
with JSON schemas), with the log's ``log_time`` (host monotonic ns), so one layout
(config/foxglove_layout.json) serves the live cart and an opened log alike. The raw records
(``/raw/<source>``) and ``/log`` stay in the log only. Runs on its own thread (``stemflex-foxglove``),
which takes the ``LiveHub``'s queue every 20 ms; a message is encoded only while a client
subscribes to its topic.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

import numpy as np
from stemflex.daemon.log import topics as log_topics
from stemflex.daemon.pipeline import output_topics
from stemflex.daemon.pipeline.sink import sample_messages
from stemflex.daemon.service.control_socket import ControlError
from stemflex.daemon.web.live_hub import LiveHub, SampleChunk
from stemflex.daemon.web.screens import thread_cpu_s
from stemflex.drivers.chain import SampleColumns

log = logging.getLogger(__name__)

TOPICS = (*output_topics.OUTPUT_TOPICS, log_topics.CONTROL, log_topics.GAP)
POLL_S = 0.02


def _columns(chunk: SampleChunk) -> SampleColumns:
    """A SampleChunk as the pipeline's SampleColumns, one record per sample (for ``sample_messages``)."""
    n = chunk.t_s.size
    return SampleColumns(np.arange(n), chunk.source, chunk.t_s, chunk.device_t_s, chunk.value)


class FoxgloveScreen:
    def __init__(self, hub: LiveHub, settings: Any) -> None:
        try:
            import foxglove
        except ImportError as exc:
            raise ControlError(
                f"foxglove: the Foxglove SDK is not installed ({exc}): pip install 'stemflex[foxglove]'"
            ) from None
        self._foxglove = foxglove
        self.settings = settings
        self.hub = hub
        self.reader = hub.reader("foxglove")
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(
                name="stemflex", host=settings.host, port=settings.port, context=self.context
            )
        except Exception as exc:
            hub.remove(self.reader)
            raise ControlError(f"foxglove: cannot listen on {settings.host}:{settings.port}: {exc}") from None
        self.port = int(self.server.port)
        self.channels = {
            t.name: foxglove.Channel(
                t.name,
                schema=foxglove.Schema(name=t.schema_name, encoding="jsonschema", data=t.schema_bytes()),
                message_encoding="json",
                context=self.context,
            )
            for t in TOPICS
        }
        self.messages = 0
        self._stop = threading.Event()
        self._native_id: int | None = None
        self.thread = threading.Thread(target=self._run, name="stemflex-foxglove", daemon=True)

    def start(self) -> FoxgloveScreen:
        self.thread.start()
        log.info("foxglove live server on ws://%s:%d", self.settings.host, self.port)
        return self

    def _run(self) -> None:
        self._native_id = threading.get_native_id()
        while not self._stop.wait(POLL_S):
            try:
                self._forward(self.reader.take())
            except Exception:  # a viewer must never take the daemon down
                log.exception("foxglove: forwarding failed")

    def _forward(self, items: list[Any]) -> None:
        channels = self.channels
        for item in items:
            if isinstance(item, SampleChunk):
                topic = "/samples/force" if item.key == "force_n" else "/samples/position"
                channel = channels[topic]
                if not channel.has_sinks():
                    continue
                cols = _columns(item)
                for message, log_t in sample_messages(
                    item.key, item.names, cols, item.log_time_ns, 0, item.t_s.size
                ):
                    channel.log(message, log_time=int(log_t))
                    self.messages += 1
            else:
                other = channels.get(item.topic)
                if other is not None and other.has_sinks():
                    other.log(item.message, log_time=int(item.log_time_ns))
                    self.messages += 1

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2.0)
        self.hub.remove(self.reader)
        try:
            self.server.stop()
        except Exception:
            log.exception("foxglove: stopping the server failed")

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "foxglove",
            "url": f"ws://{self.settings.host}:{self.port}",
            "port": self.port,
            "messages": self.messages,
            "items_dropped": self.reader.dropped,
            "cpu_s": thread_cpu_s(self._native_id),
        }
