"""Each node's parameters, published for the recorder: what made a flight goes into its
recording (issue 17), as MCAP metadata that rosbag2 readers ignore.

A node makes one :class:`ParameterRecord` after its start-up validation. It publishes a
JSON document (std_msgs/String) on :data:`PARAMETERS_TOPIC` (latched,
quad_ros.qos.PARAMETERS_QOS) at once and again after every accepted run-time change:

    {"node": "/controller", "t_ns": <the node's time of the record [ns]>,
     "changed": [names changed by this record; [] at start-up],
     "parameters": {name: value, ...every declared parameter...},
     ...extra entries the node adds (e.g. "vehicle_definition")}

``t_ns`` is the sim time from which the record is in force: for the controller and the
planner, which step on odometry stamps, one nanosecond after the latest stamp they took
(:func:`in_force_after`; 0 before any), so the step at that stamp ran with the previous
record and the next one with this; the simulator's own step time for the simulator; the
ROS clock for others (the recorder: sim time with use_sim_time). The recorder
(quad_record.recorder_node) writes each document as an MCAP metadata record named
:data:`METADATA_NAME` and never records the topic as a channel; quad_record.provenance
reads them back.
"""
from __future__ import annotations

import json
from typing import Any, Callable

from quad_ros.qos import PARAMETERS_QOS

__all__ = ['PARAMETERS_TOPIC', 'METADATA_NAME', 'ParameterRecord', 'json_value', 'in_force_after']

PARAMETERS_TOPIC = '/quad_flight/parameters'
METADATA_NAME = 'quad_flight.parameters'


def in_force_after(last_stamp_ns: int | None) -> int:
    """The time [ns] a record made now is in force from, for a node that steps on message
    stamps: just after the latest stamp it took, 0 before any."""
    return 0 if last_stamp_ns is None else int(last_stamp_ns) + 1


def json_value(v: Any) -> Any:
    """A parameter value as JSON: arrays (array.array, tuples, numpy) as lists."""
    if isinstance(v, (str, bool, int, float)) or v is None:
        return v
    if isinstance(v, dict):
        return {str(k): json_value(x) for k, x in v.items()}
    try:
        return [json_value(x) for x in v]
    except TypeError:
        return float(v)


class ParameterRecord:
    """Publishes ``node``'s parameters on PARAMETERS_TOPIC now and after every accepted
    change (a post-set-parameters callback: it runs only when a change was accepted,
    after the values are set). ``now_ns``: the node's time of a record (default: its
    ROS clock); ``extra``: entries added to every document (JSON-able)."""

    def __init__(self, node, now_ns: Callable[[], int] | None = None,
                 extra: dict | None = None):
        from std_msgs.msg import String
        self._node = node
        self._string = String
        self._now_ns = now_ns or (lambda: node.get_clock().now().nanoseconds)
        self._extra = json_value(dict(extra or {}))
        self._pub = node.create_publisher(String, PARAMETERS_TOPIC, PARAMETERS_QOS)
        node.add_post_set_parameters_callback(self._changed)
        self.documents = 0
        self.publish(())

    def document(self, changed=()) -> dict:
        values = {name: json_value(p.value)
                  for name, p in sorted(self._node.get_parameters_by_prefix('').items())}
        return {'node': self._node.get_fully_qualified_name(), 't_ns': int(self._now_ns()),
                'changed': sorted(changed), 'parameters': values, **self._extra}

    def publish(self, changed=()) -> None:
        self._pub.publish(self._string(data=json.dumps(self.document(changed),
                                                       sort_keys=True)))
        self.documents += 1

    def _changed(self, parameters) -> None:
        self.publish([p.name for p in parameters])
