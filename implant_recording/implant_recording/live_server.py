"""A server of the Foxglove WebSocket protocol (v1) for watching a running stack: read-only, bounded, counted.

What Foxglove's *Open connection -> Foxglove WebSocket* speaks (https://github.com/foxglove/ws-protocol,
docs/spec.md): the server says who it is (``serverInfo``), advertises its channels (topic, encoding, schema),
clients subscribe to channels, and every message of a subscribed channel goes to them as a binary frame (opcode
1, the subscription id, the log time in ns, the payload as it came off the wire). No ROS here: the bridge node
(implant_recording.bridge) feeds it CDR payloads and their ``ros2msg`` schemas.

Why not foxglove-sdk's server: it refuses what a client may not do, and drops the oldest messages of a client that
falls behind, inside its Rust core, with nothing a caller can count; the stack reports both on /diagnostics. The
WebSocket layer is the ``websockets`` library, on an asyncio loop of its own thread, so a client never runs on
the caller's thread.

Clients watch and nothing more, unless the caller allows publishing (``accept_publish``): the server then
advertises ``clientPublish`` (CDR only) and what a client publishes on a channel it advertised, on a topic the
caller accepts, waits for :meth:`LiveServer.take_published`. A client that asks for anything else (parameters, a
service, an asset, or publishing where it is not allowed) gets an error status and is counted (``refused``). Each
client has a bounded queue of data frames (``backlog``): a slow client loses its oldest messages (``dropped``, per
client) and never holds up :meth:`LiveServer.publish`; one whose frames cannot be written for ``SEND_TIMEOUT_S``
(it stopped reading, or vanished) is disconnected.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import websockets
from websockets.asyncio.server import ServerConnection, serve

SUBPROTOCOLS = ("foxglove.websocket.v1", "foxglove.sdk.v1")  # the spec's name first; the SDK's is the same v1
MESSAGE_DATA = 1  # binary opcode, server -> client and client -> server
STATUS_INFO, STATUS_WARNING, STATUS_ERROR = 0, 1, 2
# Requests of the spec that need a capability this server does not advertise.
REFUSED_OPS = ("getParameters", "setParameters", "subscribeParameterUpdates", "unsubscribeParameterUpdates",
               "subscribeConnectionGraph", "unsubscribeConnectionGraph", "fetchAsset")
PUBLISH_OPS = ("advertise", "unadvertise")  # refused too, unless publishing is allowed
SEND_TIMEOUT_S = 5.0  # a frame not written in this long: the client stopped reading, and is disconnected
MAX_SUBSCRIPTIONS = 4096  # per client (each costs a copy of every message of its channel)
MAX_CONTROL_QUEUE = 1000  # statuses and advertisements waiting for a client that does not read them
MAX_ID = 2**32  # subscription and channel ids are uint32 on the wire


@dataclass(frozen=True)
class Channel:
    """One advertised channel (a topic with its encoding and schema)."""

    id: int
    topic: str
    encoding: str
    schema_name: str
    schema: str
    schema_encoding: str

    def advertisement(self) -> dict:
        return {"id": self.id, "topic": self.topic, "encoding": self.encoding, "schemaName": self.schema_name,
                "schema": self.schema, "schemaEncoding": self.schema_encoding}


@dataclass
class ClientStats:
    """What one connected client got, lost and was refused."""

    address: str
    sent: int = 0
    dropped: int = 0
    refused: int = 0
    subscriptions: int = 0
    published: int = 0


@dataclass
class _Client:
    connection: ServerConnection
    stats: ClientStats
    backlog: int
    subscriptions: dict[int, int] = field(default_factory=dict)  # subscription id -> channel id
    advertised: dict[int, tuple[str, str]] = field(default_factory=dict)  # its channel id -> (topic, schema name)
    control: deque = field(default_factory=deque)  # advertisements and statuses: never dropped
    data: deque = field(default_factory=deque)
    wake: asyncio.Event = field(default_factory=asyncio.Event)

    def queue_data(self, frame: bytes) -> None:
        if len(self.data) >= self.backlog:
            self.data.popleft()
            self.stats.dropped += 1
        self.data.append(frame)
        self.wake.set()

    def queue_control(self, message: dict) -> None:
        if len(self.control) >= MAX_CONTROL_QUEUE:  # it sends requests and reads nothing: let it go
            self.connection.transport.abort()
            return
        self.control.append(json.dumps(message))
        self.wake.set()

    def forget_subscription(self, subscription: int) -> None:
        """Its frames still queued are not sent (a client warns about frames of a subscription it ended)."""
        prefix = struct.pack("<BI", MESSAGE_DATA, subscription)
        self.data = deque((f for f in self.data if not f.startswith(prefix)), self.data.maxlen)


def _wire_id(value) -> int | None:
    """A uint32 id as the protocol has them, or None for anything else (a bool, a float, a string, -1, 2**40)."""
    return value if isinstance(value, int) and not isinstance(value, bool) and 0 <= value < MAX_ID else None


class LiveServer:
    """A read-only Foxglove WebSocket server on its own thread.

    :param host: the address to listen on (127.0.0.1: this machine only).
    :param port: the TCP port (0: one the system picks; :attr:`port` says which).
    :param name: the server's name in ``serverInfo`` (Foxglove shows it).
    :param backlog: data frames queued per client before its oldest are dropped.
    :param log: ``log(level, text)`` for what a user should see (a client came or went, a refused request).
    :param accept_publish: ``accept_publish(topic, schema_name)`` -> why a client may not publish there, or None
        when it may (None: no client publishes at all). Called on the server's thread.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, name: str = "implant", backlog: int = 1024,
                 log: Callable[[str, str], None] | None = None,
                 accept_publish: Callable[[str, str], str | None] | None = None) -> None:
        self.host, self.requested_port, self.name, self.backlog = host, port, name, backlog
        self.accept_publish = accept_publish
        self._published: deque[tuple[str, str, bytes]] = deque()  # clients' messages, not taken yet (<= backlog)
        self.log = log or (lambda level, text: None)
        self.port = 0
        self.session_id = str(time.time_ns())
        self.channels: dict[int, Channel] = {}
        self.clients: dict[int, _Client] = {}  # by id(connection); touched on the loop's thread only
        self.lock = threading.Lock()  # guards what other threads read: the subscribed channels, the counters
        self._subscribed: dict[int, int] = {}  # channel id -> subscriptions, over every client
        self._finished = {"sent": 0, "dropped": 0, "refused": 0, "published": 0}  # of the clients that left
        self._published_dropped = 0
        self._next_channel = 1
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server = None
        self._stopped: asyncio.Event | None = None

    # ------------------------------------------------------------------ the caller's side (any thread)
    def start(self) -> int:
        """Listen (the thread starts here); returns the port.

        :raises OSError: when the address cannot be bound (a port in use, an address not of this machine)."""
        started = threading.Event()
        failure: list[BaseException] = []

        def run() -> None:
            self._loop = asyncio.new_event_loop()
            try:
                self._loop.run_until_complete(self._serve(started))
            except BaseException as error:  # noqa: BLE001 - handed to start()'s caller
                failure.append(error)
                started.set()
            finally:
                self._loop.close()

        self._thread = threading.Thread(target=run, name="implant-foxglove-server", daemon=True)
        self._thread.start()
        started.wait()
        if failure:
            self._thread.join()
            raise failure[0] if isinstance(failure[0], OSError) else OSError(str(failure[0]))
        return self.port

    def stop(self) -> None:
        """Close every connection and stop listening (within about a second, whatever the clients do); stopping
        twice does nothing.

        :raises RuntimeError: if the server's thread did not end (a bug: nothing it waits for is unbounded)."""
        if self._loop is not None and self._thread is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stopped.set)
            self._thread.join(timeout=10)
            if self._thread.is_alive():
                raise RuntimeError("the Foxglove server's thread did not stop in 10 s")
        self._thread = None

    def add_channel(self, topic: str, encoding: str, schema_name: str, schema: str,
                    schema_encoding: str) -> int:
        """Advertise a channel to every client (now and later); returns its id."""
        return self.add_channels([(topic, encoding, schema_name, schema, schema_encoding)])[0]

    def add_channels(self, channels: list[tuple[str, str, str, str, str]]) -> list[int]:
        """Advertise channels ``(topic, encoding, schema name, schema, schema encoding)`` in one message (a client
        that watches everything subscribes to them at once); returns their ids."""
        with self.lock:
            made = [Channel(self._next_channel + n, *fields) for n, fields in enumerate(channels)]
            self._next_channel += len(made)
        if made:
            self._call(self._advertise, made)
        return [channel.id for channel in made]

    def publish(self, messages: list[tuple[int, int, bytes]]) -> None:
        """Send ``(channel id, log time ns, payload)`` messages to the clients subscribed to their channels. Never
        blocks: the frames are queued on the server's thread."""
        if messages:
            self._call(self._fan_out, messages)

    def take_published(self) -> list[tuple[str, str, bytes]]:
        """What clients published since the last call, oldest first: ``(topic, schema name, CDR payload)``; at most
        ``backlog`` wait, the oldest beyond that are dropped (counted in :meth:`totals` as ``published_dropped``)."""
        with self.lock:
            taken = list(self._published)
            self._published.clear()
        return taken

    def subscribed_channels(self) -> set[int]:
        """The channels at least one client subscribes to now."""
        with self.lock:
            return {channel for channel, count in self._subscribed.items() if count > 0}

    def client_stats(self) -> list[ClientStats]:
        """A copy of each connected client's counts."""
        with self.lock:
            return [ClientStats(**vars(c.stats)) for c in self.clients.values()]

    def totals(self) -> dict[str, int]:
        """Messages sent, dropped, published by clients, and requests refused, over every client since the start;
        clients now."""
        with self.lock:
            totals = {key: count + sum(getattr(c.stats, key) for c in self.clients.values())
                      for key, count in self._finished.items()}
            return {"clients": len(self.clients), **totals, "published_dropped": self._published_dropped}

    def _call(self, function, *args) -> None:
        if self._loop is not None and not self._loop.is_closed():
            try:
                self._loop.call_soon_threadsafe(function, *args)
            except RuntimeError:  # the loop closed in between: the server is stopping
                pass

    # ------------------------------------------------------------------ the server's thread
    async def _serve(self, started: threading.Event) -> None:
        self._stopped = asyncio.Event()
        # A client's frames are at most 1 MiB (requests, or a published message): a bigger one closes it (1009).
        # Pings find a vanished client that sends nothing; one that stops reading is found by SEND_TIMEOUT_S.
        async with serve(self._handle, self.host, self.requested_port, subprotocols=list(SUBPROTOCOLS),
                         select_subprotocol=_select_subprotocol, compression=None, max_size=2**20,
                         ping_interval=5, ping_timeout=10) as server:
            self._server = server
            self.port = next(iter(server.sockets)).getsockname()[1]
            started.set()
            await self._stopped.wait()
            # A polite close for the clients that read, then the connection cut for those that do not.
            server.close(close_connections=False)
            closing = [asyncio.wait_for(c.connection.close(), 1.0) for c in list(self.clients.values())]
            await asyncio.gather(*closing, return_exceptions=True)
            for client in list(self.clients.values()):
                client.connection.transport.abort()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(server.wait_closed(), 2.0)

    async def _handle(self, connection: ServerConnection) -> None:
        host, port = connection.remote_address[:2]
        address = f"{host}:{port}"
        client = _Client(connection, ClientStats(address), self.backlog)
        sender = None
        try:
            with self.lock:
                self.clients[id(connection)] = client
            self.log("info", f"Foxglove client {address} connected")
            info = {"op": "serverInfo", "name": self.name, "capabilities": [], "metadata": {},
                    "sessionId": self.session_id}
            if self.accept_publish is not None:
                info.update(capabilities=["clientPublish"], supportedEncodings=["cdr"])
            client.queue_control(info)
            # At least one advertise, as the spec says, even with no channel yet.
            client.queue_control({"op": "advertise",
                                  "channels": [c.advertisement() for c in self.channels.values()]})
            sender = asyncio.create_task(self._send(client))
            async for message in connection:
                try:
                    self._on_request(client, message)
                except Exception as error:  # noqa: BLE001 - a request no check foresaw: refused, the client stays
                    self._refuse(client, f"a request that failed ({type(error).__name__}: {error})")
        except websockets.ConnectionClosed:
            pass
        finally:
            if sender is not None:
                sender.cancel()
                await asyncio.gather(sender, return_exceptions=True)
            with self.lock:
                for channel in client.subscriptions.values():
                    self._subscribed[channel] -= 1
                self.clients.pop(id(connection), None)
                client.stats.subscriptions = 0
                for key in self._finished:
                    self._finished[key] += getattr(client.stats, key)
            self.log("info", f"Foxglove client {address} left ({client.stats.sent} messages sent, "
                             f"{client.stats.dropped} dropped, {client.stats.refused} requests refused)")

    async def _send(self, client: _Client) -> None:
        try:
            while True:
                await client.wake.wait()
                client.wake.clear()
                while client.control or client.data:
                    is_data = not client.control
                    frame = client.data.popleft() if is_data else client.control.popleft()
                    await asyncio.wait_for(client.connection.send(frame), SEND_TIMEOUT_S)
                    client.stats.sent += is_data
        except websockets.ConnectionClosed:
            pass
        except TimeoutError:  # it stopped reading (or vanished): its connection is cut, _handle cleans up
            self.log("warning", f"Foxglove client {client.stats.address} read nothing for {SEND_TIMEOUT_S:g} s: "
                                "disconnected")
            client.connection.transport.abort()

    def _advertise(self, channels: list[Channel]) -> None:
        self.channels.update((channel.id, channel) for channel in channels)
        for client in self.clients.values():
            client.queue_control({"op": "advertise", "channels": [channel.advertisement() for channel in channels]})

    def _fan_out(self, messages: list[tuple[int, int, bytes]]) -> None:
        for client in [c for c in self.clients.values() if c.subscriptions]:
            by_channel: dict[int, list[int]] = {}
            for subscription, channel in client.subscriptions.items():
                by_channel.setdefault(channel, []).append(subscription)
            for channel, log_time, payload in messages:
                for subscription in by_channel.get(channel, ()):
                    client.queue_data(struct.pack("<BIQ", MESSAGE_DATA, subscription, log_time) + payload)

    def _on_request(self, client: _Client, message: str | bytes) -> None:
        if isinstance(message, bytes):
            if message[:1] == bytes([MESSAGE_DATA]) and len(message) >= 5 and self.accept_publish is not None:
                self._client_message(client, struct.unpack_from("<I", message, 1)[0], message[5:])
                return
            what = {1: "publishing", 2: "a service call"}.get(message[:1][0] if message else -1, "a binary message")
            self._refuse(client, f"{what} (this server is read-only)")
            return
        try:
            request = json.loads(message)
            op = request["op"]
        except (ValueError, KeyError, TypeError):
            self._refuse(client, "a message that is not a JSON object with an 'op'")
            return
        if op == "subscribe":
            self._subscribe(client, request.get("subscriptions"))
        elif op == "unsubscribe":
            self._unsubscribe(client, request.get("subscriptionIds"))
        elif op == "advertise" and self.accept_publish is not None:
            self._client_advertise(client, request.get("channels"))
        elif op == "unadvertise" and self.accept_publish is not None:
            for channel in request.get("channelIds") or []:
                if _wire_id(channel) is not None:
                    client.advertised.pop(channel, None)
        elif op in REFUSED_OPS or op in PUBLISH_OPS:
            self._refuse(client, f"{op!r} (this server is read-only: it advertises no capability for it)")
        else:
            self._refuse(client, f"unknown op {op!r}")

    def _subscribe(self, client: _Client, subscriptions) -> None:
        if not isinstance(subscriptions, list):
            self._refuse(client, "subscribe without a list of subscriptions")
            return
        for entry in subscriptions:
            subscription = _wire_id(entry.get("id")) if isinstance(entry, dict) else None
            channel = _wire_id(entry.get("channelId")) if isinstance(entry, dict) else None
            if subscription is None or channel is None:
                self._refuse(client, f"subscription {entry!r} (needs id and channelId, each a uint32)")
                continue
            if channel not in self.channels:
                self._status(client, STATUS_WARNING, f"no channel {channel}")
                continue
            if subscription in client.subscriptions:
                self._status(client, STATUS_WARNING, f"subscription {subscription} exists already")
                continue
            if len(client.subscriptions) >= MAX_SUBSCRIPTIONS:
                self._refuse(client, f"subscription {subscription} (at most {MAX_SUBSCRIPTIONS} per client)")
                continue
            with self.lock:
                client.subscriptions[subscription] = channel
                client.stats.subscriptions = len(client.subscriptions)
                self._subscribed[channel] = self._subscribed.get(channel, 0) + 1

    def _unsubscribe(self, client: _Client, subscription_ids) -> None:
        for subscription in subscription_ids if isinstance(subscription_ids, list) else []:
            if _wire_id(subscription) is None:
                continue
            with self.lock:
                channel = client.subscriptions.pop(subscription, None)
                client.stats.subscriptions = len(client.subscriptions)
                if channel is not None:
                    self._subscribed[channel] -= 1
            if channel is not None:
                client.forget_subscription(subscription)

    def _client_advertise(self, client: _Client, channels) -> None:
        for channel in channels if isinstance(channels, list) else []:
            channel_id = _wire_id(channel.get("id")) if isinstance(channel, dict) else None
            if channel_id is None or not isinstance(channel.get("topic"), str) or \
                    not isinstance(channel.get("encoding"), str):
                self._refuse(client, f"client channel {channel!r} (needs id, topic, encoding, schemaName)")
                continue
            topic, encoding, schema_name = channel["topic"], channel["encoding"], str(channel.get("schemaName", ""))
            reason = f"encoding {encoding!r} (cdr only)" if encoding != "cdr" else \
                self.accept_publish(topic, schema_name)
            if reason:
                self._refuse(client, f"publishing on {topic}: {reason}")
                continue
            client.advertised[channel_id] = (topic, schema_name)

    def _client_message(self, client: _Client, channel_id: int, payload: bytes) -> None:
        target = client.advertised.get(channel_id)
        if target is None:
            self._refuse(client, f"a message on client channel {channel_id}, which it has not advertised")
            return
        with self.lock:
            if len(self._published) >= self.backlog:
                self._published.popleft()
                self._published_dropped += 1
            self._published.append((*target, payload))
            client.stats.published += 1

    def _refuse(self, client: _Client, what: str) -> None:
        with self.lock:
            client.stats.refused += 1
        self._status(client, STATUS_ERROR, f"refused {what}")
        self.log("warning", f"Foxglove client {client.stats.address}: refused {what}")

    @staticmethod
    def _status(client: _Client, level: int, text: str) -> None:
        client.queue_control({"op": "status", "level": level, "message": text})


def _select_subprotocol(connection: ServerConnection, offered) -> str | None:
    """The spec's subprotocol where the client offers it, else the SDK's; a client that offers none (a plain
    WebSocket tool) is served without one."""
    return next((p for p in SUBPROTOCOLS if p in offered), None)
