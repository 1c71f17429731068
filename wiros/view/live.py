"""The view's ROS 2 source: an rclpy node that subscribes to what the graph publishes and feeds the state.

Like the demo recorder it discovers topics by type once a second (:data:`wiros.view.state.SHOWN_TYPES`), so it
follows the nodes' own names; unlike the recorder it takes no CSI frames (the counters come from the nodes'
status) and stays light beside the graph:

- no clock, no parameter services, no rosout, no publishers: nothing in the graph waits for it or paces on it;
- high-rate topics (odometry, poses, bearings, status, images) are subscribed best effort, so a view that falls
  behind costs the publishers no resends; maps and paths (published rarely, drawn until the next) reliable;
- images arrive serialized and only the newest per topic is decoded, once per ``image_period_s``.
"""

from __future__ import annotations

import importlib
import threading
import time
from typing import Any

from wiros.view.errors import ViewError
from wiros.view.state import SHOWN_TYPES, ViewState, image_shown

RELIABLE_TYPES = ("nav_msgs/msg/Path", "visualization_msgs/msg/MarkerArray", "rf_msgs/msg/ChannelSwitch",
                  "std_msgs/msg/String")
SKIPPED_TOPICS = ("/rosout", "/parameter_events")


def message_class(kind: str) -> Any:
    """The rclpy message class of ``pkg/msg/Name``."""
    pkg, _, name = kind.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


class LiveSource:
    """Subscribe and feed ``state`` until ``stop`` is set (:meth:`run`, blocking)."""

    def __init__(self, state: ViewState, *, discovery_period_s: float = 1.0, image_period_s: float = 1.0) -> None:
        self.state = state
        self.discovery_period_s = float(discovery_period_s)
        self.image_period_s = float(image_period_s)
        self.subscribed: dict[str, str] = {}            # topic -> type
        self.unavailable: dict[str, str] = {}           # type -> why its class cannot be imported
        self._raw_images: dict[str, bytes] = {}
        self._lock = threading.Lock()

    def run(self, stop: threading.Event) -> None:
        """Spin until ``stop``; :class:`ViewError` when the ROS 2 runtime is missing."""
        try:
            import rclpy
            from rclpy.executors import ExternalShutdownException
            from rclpy.signals import SignalHandlerOptions
            try:
                from rclpy.experimental import EventsExecutor as Executor   # see wiros.demo.recorder
            except ImportError:
                from rclpy.executors import SingleThreadedExecutor as Executor
        except ImportError as exc:
            raise ViewError(f"the ROS 2 runtime (rclpy) is unavailable: {exc}; `wiros view BAG` plays a bag "
                            "without it") from exc
        ctx = rclpy.Context()
        rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node("wiros_view", context=ctx, start_parameter_services=False, enable_rosout=False)
        ex = Executor(context=ctx)
        ex.add_node(node)
        next_scan = next_images = 0.0
        try:
            while not stop.is_set():
                now = time.monotonic()
                if now >= next_scan:
                    next_scan = now + self.discovery_period_s
                    self._discover(node)
                if now >= next_images:
                    next_images = now + self.image_period_s
                    self._decode_images()
                ex.spin_once(timeout_sec=0.1)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            ex.remove_node(node)
            node.destroy_node()
            ex.shutdown()
            rclpy.try_shutdown(context=ctx)

    def _discover(self, node: Any) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        for name, types in node.get_topic_names_and_types():
            if name in self.subscribed or name in SKIPPED_TOPICS:
                continue
            kind = next((t for t in types if t in SHOWN_TYPES), None)
            if kind is None or kind in self.unavailable:
                continue
            if kind == "sensor_msgs/msg/Image" and not image_shown(name):
                continue
            try:
                cls = message_class(kind)
            except (ImportError, AttributeError) as exc:
                self.unavailable[kind] = str(exc)
                self.state.drop(f"message type {kind} unavailable here ({exc.__class__.__name__})")
                continue
            reliable = kind in RELIABLE_TYPES
            qos = QoSProfile(depth=5 if reliable else 50, reliability=ReliabilityPolicy.RELIABLE if reliable
                             else ReliabilityPolicy.BEST_EFFORT)
            if kind == "sensor_msgs/msg/Image":
                node.create_subscription(cls, name, self._raw_image_callback(name), qos, raw=True)
            else:
                node.create_subscription(cls, name, self._callback(name, kind), qos)
            self.subscribed[name] = kind

    def _callback(self, topic: str, kind: str):
        state = self.state

        def on_message(msg: Any) -> None:
            state.ingest(topic, kind, msg)
        return on_message

    def _raw_image_callback(self, topic: str):
        def on_image(data: bytes) -> None:
            with self._lock:
                self._raw_images[topic] = data
        return on_image

    def _decode_images(self) -> None:
        with self._lock:
            todo, self._raw_images = self._raw_images, {}
        if not todo:
            return
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import Image
        for topic, data in todo.items():
            try:
                msg = deserialize_message(data, Image)
            except Exception:  # noqa: BLE001 - an undecodable image is a counted drop
                self.state.drop("image: undecodable message")
                continue
            self.state.ingest(topic, "sensor_msgs/msg/Image", msg)


__all__ = ["LiveSource", "message_class"]
