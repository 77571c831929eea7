"""pickgraph.clients.ros2: ROS 2 without a ROS installation, over rmw_zenoh's conventions.

- ``interfaces``: rosbags' type store of a distribution with ``ros2/pickgraph_msgs`` registered from
  its own .msg/.srv files; CDR; RIHS01 type hashes (REP 2011), services included.
- ``rmw``: rmw_zenoh's key expressions, liveliness tokens, QoS strings, attachment and GIDs (pure).
- ``node``: ``RosNode``, a ROS 2 node on one zenoh session (the only module here that uses zenoh).
- ``convert``: pickgraph's objects to ROS messages and back.
- ``bridge``: camera topics in, decisions out, ``decide`` as a ROS 2 service (``pickgraph ros2``).
- ``recording``: episodes as rosbag2 bags in MCAP storage, and their decisions read back
  (``pickgraph replay``).

Needs the ``ros2`` extra (rosbags, xxhash); nothing in pickgraph imports this package unless asked.
"""
