"""A Foxglove WebSocket client for the tests, written from the protocol's spec
(foxglove.websocket.v1, which foxglove-sdk serves as ``foxglove.sdk.v1``) with ``websockets``,
not with foxglove-sdk: the server is the SDK's, so the client and the decoding are independent
of it. Messages are decoded with rosbags from
the ros2msg schema text the server advertised, not from the project's type store."""
from __future__ import annotations

import json
import struct
import threading
import time
from collections import defaultdict
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from websockets.sync.client import connect

SUBPROTOCOLS = ['foxglove.sdk.v1', 'foxglove.websocket.v1']  # the SDK's name, the spec's
MESSAGE_DATA = 0x01  # binary opcode: uint32 subscription id, uint64 log time [ns], payload


def _typestore_from_schema(name: str, text: str) -> Any:
    """A type store with ``name`` and its dependencies, from a concatenated ros2msg schema
    (the MCAP/foxglove form: the type, then ``===`` and ``MSG: pkg/Type`` blocks)."""
    ts = get_typestore(Stores.EMPTY)
    blocks = text.split('\n' + '=' * 80 + '\n')
    types: dict = {}
    types.update(get_types_from_msg(blocks[0], name))
    for block in blocks[1:]:
        header, _, body = block.partition('\n')
        dep = header.removeprefix('MSG: ').strip()
        pkg, _, typ = dep.partition('/')
        types.update(get_types_from_msg(body, f'{pkg}/msg/{typ}' if '/msg/' not in dep
                                        else dep))
    ts.register(types)
    return ts


class FoxgloveClient:
    """Connects, records the advertised channels, subscribes to ``topics`` once advertised
    and decodes every message of theirs into ``messages[topic]`` (log time [ns], message)."""

    def __init__(self, url: str, topics: list[str]) -> None:
        self.ws = connect(url, subprotocols=SUBPROTOCOLS, open_timeout=10, legacy=True)
        self.channels: dict[str, dict] = {}
        self.messages: dict[str, list[tuple[int, Any]]] = defaultdict(list)
        self._want = set(topics)
        self._subs: dict[int, tuple[str, Any]] = {}
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            for frame in self.ws:
                if isinstance(frame, str):
                    self._on_text(json.loads(frame))
                elif frame[0] == MESSAGE_DATA:
                    sub, log_ns = struct.unpack_from('<IQ', frame, 1)
                    topic, ts = self._subs[sub]
                    msg = ts.deserialize_cdr(bytes(frame[13:]), self.channels[topic]['schemaName'])
                    with self._lock:
                        self.messages[topic].append((log_ns, msg))
        except Exception:  # noqa: BLE001 (the connection closed: the test reads what came)
            return

    def _on_text(self, op: dict) -> None:
        if op['op'] != 'advertise':
            return
        subscribe = []
        for ch in op['channels']:
            self.channels[ch['topic']] = ch
            if ch['topic'] in self._want:
                assert ch['encoding'] == 'cdr' and ch['schemaEncoding'] == 'ros2msg', ch
                sid = len(self._subs) + 1
                self._subs[sid] = (ch['topic'], _typestore_from_schema(ch['schemaName'],
                                                                       ch['schema']))
                subscribe.append({'id': sid, 'channelId': ch['id']})
        if subscribe:
            self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subscribe}))

    def subscribed(self) -> set[str]:
        return {topic for topic, _ in self._subs.values()}

    def wait(self, condition: Any, timeout_s: float) -> bool:
        """Poll ``condition(self)`` until it holds or ``timeout_s`` passes."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if condition(self):
                    return True
            time.sleep(0.02)
        return False

    def close(self) -> None:
        self.ws.close()
        self._thread.join(5.0)
