"""The fault insertion unit (FIU): a gateway between two CAN buses that forwards every frame and
applies bus faults scheduled in a fault file (docs/fiu.md).

:mod:`hil.fiu.faults`    the faults, pure and deterministic (frames, time, seeded RNG in; frames out)
:mod:`hil.fiu.plan`      fault files (TOML) -> :class:`~hil.fiu.plan.FaultPlan`, typed errors with file and key
:mod:`hil.fiu.injector`  the pipeline every frame passes, and the events it records
:mod:`hil.fiu.gateway`   the gateway in one process (:class:`~hil.fiu.gateway.TickGateway`, pumped by the
                         co-scheduled tick) or between two python-can buses (:class:`~hil.fiu.gateway.BusGateway`,
                         realtime or lockstep clock), and the event log (JSON lines + a Rerun event queue)
:mod:`hil.fiu.telemetry` the gateway's counts for the rig's telemetry publisher (``hil fiu``'s Rerun recording)
:mod:`hil.fiu.bench`     ``python -m hil.fiu.bench``: the pipeline's cost a frame

It sits above the wire (it builds faulty frames with the DBC's codec and E2E) and below the
runtime and the CLI (``hil fiu``, ``hil run --fiu``).
"""
