"""The thin layers around the control laws: fixed-rate clock, health monitor, CAN nodes.

``hil.control`` computes; this package times, moves frames and watches channel health.
"""
