"""The rclpy Node base of every quad_flight node: entities without QoS event handlers.

rclpy gives each publisher and subscription default QoS event handlers (an
"incompatible QoS" and an "incompatible type" warning). With the EventsExecutor
(quad_ros.common: the default executor) registering them calls
``rmw_event_set_callback``, which in rmw_fastrtps 8.4.3 (these wheels) holds the
entity's event mutex while it asks the DataReader / DataWriter for its status, that
is, while it takes the reader's mutex; a Fast DDS thread that is matching the same
entity at that moment holds the reader's mutex and waits for the event mutex. The
two wait for each other for ever: an AB-BA lock-order inversion, fixed upstream in
rmw_fastrtps#890 (2026-06), not in 8.4.3. The executor thread holds the GIL there,
so the process also ignores SIGINT. The window is the registration of an entity that
matches while it is registered: a recorder subscribing to a topic that is already
being published. (A recorder wedge seen in CI, stuck in spin_once with the GIL held while
it registered a fresh subscription with data arriving, was first taken for this; it came
again with these handlers gone, so the recorder now runs the SingleThreadedExecutor,
quad_record.recorder_node. This file removes the one inversion that is documented.)

:class:`QuadNode` therefore creates publishers and subscriptions with no default
event handlers (``use_default_callbacks=False``): the executor never calls
``rmw_event_set_callback`` nor ``rmw_take_event``. What is given up is rclpy's
warning on an incompatible QoS offer; the other side of such a connection, a
default rclpy or rclcpp node, still prints it, and the recorder adapts its QoS to
the offers anyway. A caller that passes its own ``event_callbacks`` gets them.
The TimeSource's /clock subscription and the /parameter_events publisher are made
through these methods too (rclpy creates them via ``self.create_*``).
"""
from __future__ import annotations

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node

__all__ = ['QuadNode']


class QuadNode(Node):
    """rclpy Node whose publishers and subscriptions carry no default QoS event
    handlers (module docstring: a lock-order inversion in rmw_fastrtps 8.4.3)."""

    def create_publisher(self, *args, event_callbacks=None, **kwargs):
        if event_callbacks is None:
            event_callbacks = PublisherEventCallbacks(use_default_callbacks=False)
        return super().create_publisher(*args, event_callbacks=event_callbacks, **kwargs)

    def create_subscription(self, *args, event_callbacks=None, **kwargs):
        if event_callbacks is None:
            event_callbacks = SubscriptionEventCallbacks(use_default_callbacks=False)
        return super().create_subscription(*args, event_callbacks=event_callbacks, **kwargs)
