"""Transports: adapters that move a robot's (topic, bytes) pairs between robots.

``inproc`` runs every robot in this process over an in-memory bus; ``zenoh`` runs each robot
as its own OS process over Eclipse Zenoh. Both drive the very same :class:`node.robot.Robot`.
"""
