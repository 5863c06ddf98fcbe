"""Robot processes for consensus-based multi-robot task allocation over an emulated
synchronous-transmission radio.

Layers, from the wire up:
  rng       explicit, seeded random streams (no global random anywhere)
  radio     the one pure reception function (udg / logdistance, CI, capture)
  wire      the only module that turns records into bytes and back
  shim      sans-I/O synchronized-slot radio shim (conservative lookahead sync)
  chaos     sans-I/O Chaos all-to-all protocol with pluggable merge operators
  robot     one robot = shim + protocol + application, transport-agnostic
  transport zenoh (one OS process per robot) and inproc (same code, one process)
"""

__version__ = "0.1.0"
