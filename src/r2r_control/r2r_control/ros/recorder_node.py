"""``recorder``: writes a run to a rosbag2 bag with the pure-Python ``rosbags`` library.

Records every topic of the stack (``r2r_control.topics.RECORDED_TOPICS``) as the
serialized bytes received (raw subscriptions: nothing is decoded or re-encoded), with
its real type and offered QoS, plus the run's full parameter set (``/r2r/run_parameters``
and the bag metadata), so that a bag alone says how it was made.  MCAP storage by
default (Jazzy's default); ``recorder.storage: sqlite3`` also works.

Log times are the sample stamps (``header.stamp``) of the signal topics, so a replay
keeps the run's timing; other topics get the latest sample stamp seen.  A sample the
plant re-sends (same stamp) is recorded once.

The bag is finished when the plant reports the end of the run (after the last
samples arrived, at most ``recorder.finish_timeout`` s later), on SIGINT/SIGTERM, or
when the node is destroyed.

Run: ``ros2 run r2r_control recorder --ros-args --params-file config/paper_scenario.yaml
-p recorder.bag_path:=bags/my_run``
"""

from __future__ import annotations

import datetime as _dt
import os
import struct
import sys
import time
from typing import Any, Dict, Optional

from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_parameter_events)
from rcl_interfaces.msg import ParameterEvent
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from r2r_control import topics
from r2r_control.bagio import BagError, BagWriter
from r2r_control.core.parameters import ParameterError, node_table
from r2r_control.ros.node_runtime import QOS_LATCHED, QOS_STATUS_WATCH, StackNode, run_node
from r2r_control.ros.param_table import ParameterGuard, declare_table
from r2r_control.ros.status import END_STATES, parse_status

#: Deep reliable queues: the recorder must never lose a sample, even when it falls behind
#: for a moment (a reliable KEEP_LAST writer drops what does not fit the reader's queue).
QOS_RECORD = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE,
                        history=HistoryPolicy.KEEP_LAST, depth=10000)

_STAMP = struct.Struct("<iI")   # header.stamp after the 4-byte CDR encapsulation header

_TYPES = {topics.JOINT_STATE: JointState, topics.STRING: String,
          topics.CLOCK_TYPE: ClockMsg, topics.PARAMETER_EVENT_TYPE: ParameterEvent}


def default_bag_path(label: str = "run") -> str:
    """``bags/<label>_<UTC time>`` (relative to the working directory)."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S_%fZ")
    return os.path.join("bags", f"{label}_{stamp}")


class RecorderNode(StackNode):
    """Raw-subscribes to the stack's topics and writes them to a bag."""

    realtime_priority_offset = 1  # one below the loop nodes (see run_node)

    def __init__(self, node_name: str = "recorder"):
        super().__init__(node_name)
        self.specs = node_table("recorder")
        self.params: Dict[str, Any] = declare_table(self, self.specs)
        # run-time sets are checked against the same table as in the other nodes (without
        # it rclpy alone accepts e.g. controller.k_T2 = 0 or an eps the rate cannot use)
        self.guard = ParameterGuard(self, self.specs, None, self.params)
        p = self.params
        self.path = p["recorder.bag_path"] or default_bag_path()
        self.writer: Optional[BagWriter] = None
        try:
            self.writer = BagWriter(self.path, storage=p["recorder.storage"], run_parameters=p,
                                    description=f"r2r_control run, loop.mode={p['loop.mode']}")
        except (OSError, BagError) as exc:
            # e.g. the bag exists already: refuse before touching anything
            raise ParameterError([f"recorder.bag_path = {self.path!r}: {exc}"]) from None
        self.counts: Dict[str, int] = {t: 0 for t in topics.RECORDED_TOPICS}
        self.duplicates = 0
        self._last_stamp: Dict[str, int] = {}
        self._latest_sample_ns = 0
        self._last_message_wall = time.perf_counter()
        self._end_status: Optional[Dict[str, Any]] = None
        self._end_wall = 0.0
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)

        wait_for = [t.strip() for t in p["recorder.wait_for_topics"].split(",") if t.strip()]
        unknown = [t for t in wait_for if t not in topics.RECORDED_TOPICS]
        if unknown:
            raise ParameterError([f"recorder.wait_for_topics names topics this recorder does "
                                  f"not record: {unknown}"])
        needed = []
        for topic, msgtype in topics.RECORDED_TOPICS.items():
            latched = topic in topics.LATCHED_TOPICS
            self.writer.add_topic(topic, msgtype, latched=latched)
            events = None
            if topic == topics.PARAMETER_EVENTS:
                qos = qos_profile_parameter_events
            elif topic == topics.STATUS:
                qos = QOS_STATUS_WATCH
                events = SubscriptionEventCallbacks(liveliness=self._on_plant_liveliness)
            elif latched:
                qos = QOS_LATCHED
            else:
                qos = QOS_RECORD
            if topic == topics.MEASUREMENT:
                continue        # subscribed last: the plant starts when it sees this one
            sub = self.create_subscription(_TYPES[msgtype], topic,
                                           self._callback(topic, msgtype), qos, raw=True,
                                           event_callbacks=events)
            if topic in wait_for:
                needed.append(sub)
        self.when_matched(needed, lambda: self.create_subscription(
            JointState, topics.MEASUREMENT,
            self._callback(topics.MEASUREMENT, topics.JOINT_STATE), QOS_RECORD, raw=True))
        self._finish_timer = None
        # a plant that ends without a final status we heard (killed, or we were starved
        # while it lingered) must not leave the recorder waiting for ever
        self._plant_seen = False
        self._plant_lost = False
        self._plant_watch = self.create_timer(0.5, self._watch_plant, clock=self.steady)
        self.get_logger().info(f"recording {len(topics.RECORDED_TOPICS)} topics to {self.path} "
                               f"({p['recorder.storage']})")

    def _callback(self, topic: str, msgtype: str):
        signal = msgtype == topics.JOINT_STATE
        is_clock = topic == topics.CLOCK
        is_status = topic == topics.STATUS

        def on_message(raw: bytes) -> None:
            if self.writer is None:
                return
            if signal or is_clock:
                sec, nsec = _STAMP.unpack_from(raw, 4)
                stamp = sec * 1_000_000_000 + nsec
                if signal:
                    last = self._last_stamp.get(topic)
                    if last is not None and stamp <= last:
                        self.duplicates += 1     # a re-sent sample
                        return
                    self._last_stamp[topic] = stamp
                    if stamp > self._latest_sample_ns:
                        self._latest_sample_ns = stamp
            else:
                stamp = self._latest_sample_ns
            self.writer.write_raw(topic, stamp, raw)
            self.counts[topic] += 1
            self._last_message_wall = time.perf_counter()
            if is_status:
                self._on_status(raw)

        return on_message

    def _on_status(self, raw: bytes) -> None:
        from rclpy.serialization import deserialize_message
        status = parse_status(deserialize_message(raw, String).data)
        if status.get("state") in END_STATES and self._end_status is None:
            self._end_status = status
            self._end_wall = time.perf_counter()
            self._finish_timer = self.create_timer(0.05, self._maybe_finish, clock=self.steady)

    def _on_plant_liveliness(self, event) -> None:
        """DDS liveliness of the /r2r/status publishers (the plant offers a 1 s lease)."""
        if event.alive_count > 0:
            self._plant_seen, self._plant_lost = True, False
        elif self._plant_seen:
            self._plant_lost = True

    def _watch_plant(self) -> None:
        if self._end_status is not None or self.writer is None:
            self._plant_watch.cancel()
            return
        if not self._plant_lost and self.count_publishers(topics.STATUS) > 0:
            self._plant_seen = True
            return
        # the plant is gone (liveliness lost, or it left the graph): finish once quiet
        if self._plant_seen and time.perf_counter() - self._last_message_wall >= 1.0:
            self._plant_watch.cancel()
            self.close()
            self.request_shutdown(
                3, f"bag {self.path} is INCOMPLETE: the plant left without a final status "
                   f"(recorded {self.counts[topics.MEASUREMENT]} measurements)")

    def _maybe_finish(self) -> None:
        """Close the bag once the run is over and everything is in: the measurements
        are complete, the producers have left the graph (they leave only when this
        reader has acknowledged all they sent: StackNode.shutdown_when_delivered) and
        nothing came for 0.2 s; or ``recorder.finish_timeout`` after the end."""
        now = time.perf_counter()
        # samples the plant dropped on purpose (fault injection) never come
        expected = (int(self._end_status.get("samples", 0))
                    - int(self._end_status.get("dropped_samples", 0)))
        complete = self.counts[topics.MEASUREMENT] >= expected
        quiet = now - self._last_message_wall >= 0.2
        timed_out = now - self._end_wall >= self.params["recorder.finish_timeout"]
        producers_left = complete and quiet and not any(
            self.count_publishers(t) for t in topics.SIGNAL_TOPICS)
        if producers_left or timed_out:
            self._finish_timer.cancel()
            self.close()
            if timed_out and not complete:
                # the bag is readable but misses samples: say so and fail the run (exit 3)
                self.request_shutdown(
                    3, f"bag {self.path} is INCOMPLETE: {self.counts[topics.MEASUREMENT]} of "
                       f"{expected} measurements arrived within recorder.finish_timeout")
            else:
                self.request_shutdown(0, f"bag {self.path} closed")

    def close(self) -> None:
        """Finish the bag (idempotent)."""
        if self.writer is None:
            return
        writer, self.writer = self.writer, None
        writer.close()
        summary = ", ".join(f"{t} {n}" for t, n in self.counts.items() if n)
        self.get_logger().info(f"bag closed: {self.path} ({summary}; {self.duplicates} "
                               "re-sent samples skipped)")

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def main(args=None) -> int:
    return run_node(RecorderNode, args)


if __name__ == "__main__":
    sys.exit(main())
