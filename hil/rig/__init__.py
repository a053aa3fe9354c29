"""The rig's interface layer, under both nodes (the controller and the plant emulator).

What both sides of the bus agree on, and nothing of either side:

clock    fixed-rate deadlines and the loops' timing statistics
frames   which signal of which DBC message carries which channel's quantity, channel and
         node modes, heartbeats, the schedule of who sends what on which tick, the bounded
         receive loop
hygiene  the real-time measures of a node's process (GC, SCHED_FIFO, CPU, memory) and their options
node     the node skeleton: one tick body per node on a pluggable clock (realtime deadlines, or
         the lockstep handshake as leader or follower), counted sends, stop, finish, timing

It depends downward only (``hil.params``, ``hil.wire``, ``hil.jit``); ``hil.runtime`` (the controller)
and ``plant_emulator`` both depend on it and never on each other.
"""
