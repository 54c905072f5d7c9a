"""Foxglove bridge node: the stack's topics, live, to Foxglove over WebSocket (no ROS on the viewer's side).

What foxglove_bridge does for navigation2 users, in the stack's own terms: every topic of the ROS graph is
advertised as a channel with the schema text the recorder writes (``ros2msg``, implant_recording.interfaces) and
CDR payloads as they come off the wire, so that *Open connection -> Foxglove WebSocket* with
docs/foxglove-layout.json shows what the bag shows. A topic is subscribed in ROS only while some client subscribes
to its channel (a viewer that watches the joint states costs the simulator no markers), in batches through a
:class:`~implant_ros.tap.Tap` as the recorder does; the WebSocket side (implant_recording.live_server) runs on its
own thread and queues at most ``backlog`` messages per client, so a slow or vanished client never holds up the
stack: it loses its oldest messages, counted on /diagnostics with the requests refused.

Clients may publish only where the user allows it (``client_publish``, on ``client_publish_topics``: by default
``sim/commands``, the untagged actions a teleoperator or a Foxglove Publish panel sends); parameters and services
are always refused.

Managed: configure checks the parameters and starts listening (a port in use is a configure failure naming it);
activate discovers the topics and forwards what clients subscribe to; deactivate stops forwarding (clients stay
connected); cleanup closes every connection.
"""

from __future__ import annotations

from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message

from implant_recording.interfaces import message_class, ros2msg_schema, subscription_qos
from implant_recording.live_server import LiveServer
from implant_ros.managed import ManagedNode, ParameterError, ParameterSpec
from implant_ros.runner import run_node
from implant_ros.tap import Tap

DEFAULT_PORT = 8765  # Foxglove's default for a WebSocket connection
LOOPBACK = "127.0.0.1"

PARAMETERS = [
    ParameterSpec("host", LOOPBACK, "address to listen on (127.0.0.1: this machine only; 0.0.0.0: every "
                  "interface, e.g. in a container whose port is published)"),
    ParameterSpec("port", DEFAULT_PORT, "TCP port of the WebSocket server (0: one the system picks, logged)",
                  low=0, high=65535),
    ParameterSpec("topics", [""], "topics to serve ([''] = every topic)"),
    ParameterSpec("exclude", [""], "topics not to serve"),
    ParameterSpec("backlog", 1024, "messages queued per client before its oldest are dropped (a slow client)",
                  low=1, high=1_000_000),
    ParameterSpec("discovery_period", 0.25, "seconds between looks for new topics and client subscriptions",
                  low=0.01),
    ParameterSpec("poll_period", 0.02, "seconds between takes of what waits in the subscriptions", low=0.001,
                  high=1.0),
    ParameterSpec("client_publish", False, "let clients publish (CDR) on the client_publish_topics, e.g. a joystick "
                  "or Foxglove's Publish panel on sim/commands (false: read-only)"),
    ParameterSpec("client_publish_topics", ["sim/commands"], "the topics clients may publish on, with "
                  "client_publish"),
]

ALWAYS_EXCLUDED = ("/parameter_events", "/rosout")


class FoxgloveBridgeNode(ManagedNode):
    """Serves the stack's topics to Foxglove WebSocket clients, read-only."""

    PARAMETERS = PARAMETERS

    def __init__(self, **kwargs) -> None:
        super().__init__("implant_foxglove_bridge", **kwargs)
        self.server: LiveServer | None = None
        self.tap: Tap | None = None
        self.channels: dict[str, int] = {}  # topic -> channel id (advertised)
        self.types_by_topic: dict[str, str] = {}
        self.qos_by_topic: dict[str, QoSProfile] = {}
        self.subscriptions_by_topic: dict[str, object] = {}  # the topics some client watches now
        self.client_publishers: dict[tuple[str, str], object] = {}  # (topic, type) -> publisher, made on demand
        self.forwarding_timers: list = []

    def configure(self, values: dict) -> None:
        # Names as the graph has them ("sim/robot_markers" under the node's namespace is "/sim/robot_markers").
        self.wanted = [self.resolve_topic_name(t) for t in values["topics"] if t]
        self.excluded = {self.resolve_topic_name(t) for t in values["exclude"] if t} | set(ALWAYS_EXCLUDED)
        self.discovery_period, self.poll_period = values["discovery_period"], values["poll_period"]
        # Resolved here (the ROS thread): the server's thread only compares names.
        self.publish_topics = {self.resolve_topic_name(t) for t in values["client_publish_topics"] if t}
        self.client_messages_refused = 0
        self._warned_at = (0, 0)  # drops and refusals already reported as a warning
        self.server = LiveServer(values["host"], values["port"], name=f"implant ({self.get_fully_qualified_name()})",
                                 backlog=values["backlog"], log=self._log,
                                 accept_publish=self._accept_publish if values["client_publish"] else None)
        try:
            port = self.server.start()
        except OSError as error:
            self.server = None
            raise ParameterError(f"parameter 'host'/'port': cannot listen on {values['host']}:{values['port']}: "
                                 f"{error.strerror or error}") from None
        self.tap = Tap(self)
        self.url = f"ws://{values['host']}:{port}"
        self.get_logger().info(f"Foxglove WebSocket server at {self.url} (Foxglove: Open connection -> Foxglove "
                               "WebSocket)")

    def activate(self) -> None:
        # What clients sent while the node was inactive is stale (a teleoperator's old commands): not published.
        self.client_messages_refused += len(self.server.take_published())
        self.forwarding_timers = [self.create_timer(self.discovery_period, self.discover),
                       self.create_timer(self.poll_period, self.forward)]
        self.discover()

    def deactivate(self) -> None:
        self.destroy_entities(self.forwarding_timers)
        self.forward()
        self.client_messages_refused += len(self.server.take_published())
        for subscription in self.subscriptions_by_topic.values():
            self.tap.unsubscribe(subscription)
        self.subscriptions_by_topic.clear()

    def cleanup(self) -> None:
        for publisher in self.client_publishers.values():
            self.destroy_publisher(publisher)
        self.client_publishers.clear()
        if self.server is not None:
            self.server.stop()
            self.server = None
        if self.tap is not None:
            self.tap.destroy()
            self.tap = None
        self.channels.clear()
        self.types_by_topic.clear()
        self.qos_by_topic.clear()

    def diagnostics(self) -> tuple[str, dict, bool]:
        if self.server is None:
            return "not serving", {}, False
        totals = self.server.totals()
        values = {"url": self.url, "clients": totals["clients"], "channels": len(self.channels),
                  "topics_watched": len(self.subscriptions_by_topic), "messages_sent": totals["sent"],
                  "messages_dropped": totals["dropped"], "requests_refused": totals["refused"],
                  "messages_from_clients": totals["published"],
                  "messages_from_clients_dropped": totals["published_dropped"] + self.client_messages_refused}
        for n, client in enumerate(self.server.client_stats()):
            values[f"client_{n}"] = (f"{client.address}: {client.subscriptions} subscriptions, {client.sent} sent, "
                                     f"{client.dropped} dropped, {client.refused} refused")
        # WARN while clients lose messages or are refused, not for the rest of the run after one such event.
        now = (totals["dropped"], totals["refused"])
        warn, self._warned_at = now != self._warned_at, now
        return f"serving {self.url}", values, warn

    def discover(self) -> None:
        """Advertise the topics that appeared; subscribe to those a client now watches, unsubscribe the others."""
        new = []
        for topic, types in self.get_topic_names_and_types():
            if topic in self.channels or topic in self.excluded or (self.wanted and topic not in self.wanted):
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            try:
                schema = ros2msg_schema(types[0])
            except ValueError as error:
                self.get_logger().warning(f"not serving {topic}: {error}")
                self.excluded.add(topic)
                continue
            self.qos_by_topic[topic] = subscription_qos([p.qos_profile for p in publishers])
            new.append((topic, "cdr", types[0], schema, "ros2msg"))
            self.types_by_topic[topic] = types[0]
        self.channels.update(zip((fields[0] for fields in new), self.server.add_channels(new)))
        watched = self.server.subscribed_channels()
        for topic, channel in self.channels.items():
            subscribed = topic in self.subscriptions_by_topic
            if channel in watched and not subscribed:
                self.subscriptions_by_topic[topic] = self.tap.subscribe(
                    message_class(self.types_by_topic[topic]), topic, self.qos_by_topic[topic], raw=True)
            elif channel not in watched and subscribed:
                self.tap.unsubscribe(self.subscriptions_by_topic.pop(topic))

    def forward(self) -> None:
        """Hand what waits in the subscriptions to the server, in receive-time order."""
        batch = []
        for topic, subscription in self.subscriptions_by_topic.items():
            channel = self.channels[topic]
            batch += [(received, channel, data) for data, received, _ in Tap.take(subscription, raw=True)]
        batch.sort(key=lambda m: m[0])
        self.server.publish([(channel, received, data) for received, channel, data in batch])
        for topic, schema_name, data in self.server.take_published():
            self.publish_for_client(topic, schema_name, data)

    def publish_for_client(self, topic: str, schema_name: str, data: bytes) -> None:
        """Publish what a client sent, if it is a well-formed message of the type the topic carries (a subscriber's
        executor is spared bytes that do not deserialize)."""
        name = topic if topic.startswith("/") else "/" + topic
        kind = message_class(schema_name)
        try:
            deserialize_message(data, kind)
        except Exception as error:  # noqa: BLE001 - rclpy raises its own errors for bad CDR
            self.client_messages_refused += 1
            self.get_logger().warning(f"a Foxglove client's message on {name} is not a {schema_name}: {error}",
                                      throttle_duration_sec=1.0)
            return
        publisher = self.client_publishers.get((name, schema_name))
        if publisher is None:
            carried = {t for topic_name, types in self.get_topic_names_and_types() if topic_name == name for t in types}
            if carried and schema_name not in carried:
                self.client_messages_refused += 1
                self.get_logger().warning(f"a Foxglove client publishes {schema_name} on {name}, which carries "
                                          f"{', '.join(sorted(carried))}: not published", throttle_duration_sec=1.0)
                return
            publisher = self.client_publishers[(name, schema_name)] = self.create_publisher(
                kind, name, QoSProfile(depth=10))
        publisher.publish(data)  # the CDR bytes as the client wrote them

    def _accept_publish(self, topic: str, schema_name: str) -> str | None:
        """Why a client may not publish ``schema_name`` on ``topic`` (None: it may)."""
        name = topic if topic.startswith("/") else "/" + topic
        if name not in self.publish_topics:
            return f"not one of client_publish_topics {sorted(self.publish_topics)}"
        try:
            message_class(schema_name)
        except ValueError as error:
            return str(error)
        known = self.types_by_topic.get(name)
        if known is not None and known != schema_name:
            return f"{name} carries {known}, not {schema_name}"
        return None

    def _log(self, level: str, text: str) -> None:
        if level == "warning":  # a client's refused requests: counted on /diagnostics, logged once a second
            self.get_logger().warning(text, throttle_duration_sec=1.0)
        else:
            self.get_logger().info(text)


def main(args: list[str] | None = None) -> int:
    return run_node(FoxgloveBridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
