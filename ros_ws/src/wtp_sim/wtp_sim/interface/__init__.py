"""The graph's ROS-free interface: what every node and the offline code agree on, without ROS.

The typed records of every message (:mod:`~wtp_sim.interface.records`), the topic and service
table with QoS as data (:mod:`~wtp_sim.interface.topics`), the one record <-> message-field
conversion (:mod:`~wtp_sim.interface.messages`), the dataclass-driven command-line options and
node parameters (:mod:`~wtp_sim.interface.options`), the message authentication
(:mod:`~wtp_sim.interface.auth`) and the signal handling of the nodes' ``main``
(:mod:`~wtp_sim.interface.shutdown`). It sits in ``wtp_sim`` because the simulator node needs it
and ``wtp_sim`` imports no other wtp package (docs/design.md, "Where the graph's interface lives").
"""
