"""Replay of recorded episodes: check a bag against its decisions (``check``), draw it (``render``),
republish it (``republish_node``, ROS). ``python -m wtp_meta.replay --help``."""
