"""Write and read rosbag2 bags of the R2R stack with the pure-Python ``rosbags``.

This module does not import rclpy: the in-process simulation writes bags with
it and the analysis tools read them, neither needs a ROS installation.  The
bags are ordinary rosbag2 bags (metadata version 9, as written by ROS 2 Jazzy)
that ``ros2 bag info/play`` understands, and bags recorded with
``ros2 bag record`` can be read here.  Tested with ``rosbags==0.11.9``.

Message conventions (all topics ``sensor_msgs/msg/JointState`` stamped with the
sample time in ``header.stamp``, the run id ``loop.run_id`` in ``header.frame_id``):

``/r2r/measurement``
    name = ``["unwinder", "rewinder", "web"]``;
    position = [theta_u rad, theta_r rad, web length fed m];
    velocity = [omega_u rad/s, omega_r rad/s, line speed m/s];
    effort = [torque_u N m, torque_r N m (applied over the interval ending at
    the stamp), tension N].
``/r2r/command``
    name = ``["unwinder", "rewinder"]``; effort = [M_u, M_r] N m;
    position/velocity empty.
labeled vector topics (``/r2r/disturbance_estimate``, ``/r2r/truth``,
``/r2r/controller/internals``, ...)
    name = signal labels, effort = the values, position/velocity empty.
``/clock``
    ``rosgraph_msgs/msg/Clock``.
``/r2r/run_parameters``
    ``std_msgs/msg/String`` with the run's flat parameter set as YAML, written
    once at the start with a latched QoS (reliable + transient_local).  The
    same YAML is also stored in the bag metadata ``custom_data`` under
    ``r2r.run_parameters``.

Storage notes (measured with rosbags 0.11.9, see ``test/test_bagio.py``)
-----------------------------------------------------------------------
* MCAP is written with ``rosbags.rosbag2.Writer(path, version=9,
  storage_plugin=StoragePlugin.MCAP)``.  Messages are collected in an
  in-memory chunk that is written to the file once it holds more than 1 MiB
  (hard-coded ``2**20`` in ``McapWriter.write``, no option).  The summary, the
  footer and ``metadata.yaml`` are written only by ``close()``.  A writer
  killed with SIGKILL leaves an ``.mcap`` without footer that rosbags refuses
  to open ("File end magic is invalid"), and no ``metadata.yaml``.
  :class:`BagWriter` therefore closes the pending chunk every
  ``flush_interval_s`` seconds of wall time (default 1 s), and
  :func:`recover_bag` rebuilds a readable bag from every complete chunk.
  The loss after a SIGKILL is the pending chunk: at most ``flush_interval_s``
  of wall time and at most 1 MiB of messages (about 5000 JointState messages).
* sqlite3 is written by rosbags inside a single transaction that is committed
  only by ``close()``: a SIGKILL loses everything.  :class:`BagWriter`
  commits every ``flush_interval_s`` and every 1 MiB of messages, which bounds
  the loss the same way; :func:`recover_bag` rolls the killed transaction
  back and writes the missing ``metadata.yaml``.
* Fast DDS' ``rclpy.serialization.serialize_message`` returns its *estimated*
  size, not the used one: when a float64 sequence of a JointState is empty
  the buffer usually ends with 4 to 12 bytes of garbage (uninitialized
  memory); the exact count depends on the alignment of the name strings.
  With rmw_fastrtps_cpp this happens for ``/r2r/command`` and every labeled
  vector topic of the stack (empty position/velocity: 8 extra bytes), not for
  ``/r2r/measurement``.  rosbags' ``Typestore.deserialize_cdr`` tolerates at
  most 3 trailing bytes and raises ``SerdeError('CDR message size mismatch')``
  on those buffers.  :meth:`BagWriter.write_raw` therefore parses every message, refuses
  bytes that do not decode as the topic's type, and stores the message without
  the trailing bytes (which ROS 2 never reads); :func:`read_bag` decodes
  tolerantly, so bags recorded elsewhere with such bytes are read as well.
  Messages received through a DDS subscription (``raw=True``) carried no such
  bytes in a test with rmw_fastrtps_cpp, and messages serialized by rosbags
  never do.
* Reading a 600 000-message ``/r2r/measurement`` topic takes 2-3 s from
  MCAP (about 1.2 s of it is rosbags' own message iteration) and 1-2 s from
  sqlite3; writing it 3-5 s.  A whole 10-minute 1 kHz run (6 topics, 3.6 M
  messages, 683 MiB MCAP) reads in about 20 s.  In an MCAP bag every chunk
  holds every topic, so reading one topic costs nearly as much as reading all
  of them: ask for all needed topics in one :func:`read_bag` call.
  Sizes per 1000 messages (MCAP): measurement 198 KiB (56 KiB with
  ``compress=True``), command 128 KiB, 5-label vector 175 KiB, clock 58 KiB.
"""

from __future__ import annotations

from r2r_control.dataio.bagio.conventions import (
    PathLike,
    STORAGE_DEFAULT,
    STORAGES,
    JOINT_STATE,
    CLOCK,
    STRING,
    PARAMETER_EVENT,
    TOPIC_MEASUREMENT,
    TOPIC_COMMAND,
    TOPIC_DISTURBANCE_ESTIMATE,
    TOPIC_TRUTH,
    TOPIC_CONTROLLER_INTERNALS,
    TOPIC_CLOCK,
    TOPIC_RUN_PARAMETERS,
    TOPIC_STATUS,
    TOPIC_PARAMETER_EVENTS,
    MEASUREMENT_NAMES,
    COMMAND_NAMES,
    EXPECTED_TYPES,
    CUSTOM_KEY_PARAMETERS,
    CUSTOM_KEY_DESCRIPTION,
    CUSTOM_KEY_RECOVERED,
    CUSTOM_KEY_COMPLETE,
    CUSTOM_KEY_INCOMPLETE_REASON,
    CUSTOM_KEY_MISSING,
    CUSTOM_KEY_END_STATUS,
    QOS_CONTROL,
    QOS_LATCHED,
    BagError,
)
from r2r_control.dataio.bagio.writer import (
    BagWriter,
)
from r2r_control.dataio.bagio.reader import (
    TopicData,
    read_bag,
    first_joint_names,
    read_run_parameters,
    bag_summary,
    read_health,
    read_strings,
    HealthReport,
)
from r2r_control.dataio.bagio.recovery import (
    recover_bag,
)

__all__ = [
    "PathLike",
    "STORAGE_DEFAULT",
    "STORAGES",
    "JOINT_STATE",
    "CLOCK",
    "STRING",
    "PARAMETER_EVENT",
    "TOPIC_MEASUREMENT",
    "TOPIC_COMMAND",
    "TOPIC_DISTURBANCE_ESTIMATE",
    "TOPIC_TRUTH",
    "TOPIC_CONTROLLER_INTERNALS",
    "TOPIC_CLOCK",
    "TOPIC_RUN_PARAMETERS",
    "TOPIC_STATUS",
    "TOPIC_PARAMETER_EVENTS",
    "MEASUREMENT_NAMES",
    "COMMAND_NAMES",
    "EXPECTED_TYPES",
    "CUSTOM_KEY_PARAMETERS",
    "CUSTOM_KEY_DESCRIPTION",
    "CUSTOM_KEY_RECOVERED",
    "CUSTOM_KEY_COMPLETE",
    "CUSTOM_KEY_INCOMPLETE_REASON",
    "CUSTOM_KEY_MISSING",
    "CUSTOM_KEY_END_STATUS",
    "QOS_CONTROL",
    "QOS_LATCHED",
    "BagError",
    "BagWriter",
    "TopicData",
    "read_bag",
    "first_joint_names",
    "read_run_parameters",
    "bag_summary",
    "read_health",
    "read_strings",
    "HealthReport",
    "recover_bag",
]
