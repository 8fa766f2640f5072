"""Bringing up the ROS 2 graph: which artefacts to run (``artefacts``), the command (``command``),
the supervised child processes (``processes``) and the one-process composition (``composed_node``).

``python -m wtp_meta.bringup`` (or the ``bringup`` executable) runs the command.
"""
