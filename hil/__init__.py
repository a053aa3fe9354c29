"""rudder-hil: a hardware-in-the-loop rig for a triple-redundant electro-hydraulic rudder.

Packages
--------
hil.params     physical parameters shared by the plant and the controller design
hil.wire       the CAN database, codec, end-to-end protection and bus factory
hil.control    control laws as pure functions of numpy arrays (no CAN imports)
hil.runtime    the fixed-rate loop, channel health monitor and the controller CAN node
hil.telemetry  every Rerun call of the project
hil.cli        the ``hil`` command and its subcommands, one module each
"""

__version__ = "0.1.0"
