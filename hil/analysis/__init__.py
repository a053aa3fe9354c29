"""Offline analysis of the control laws: comparison, sensitivity sweeps, Monte Carlo, the results report.

Everything here drives the offline closed loop of :mod:`hil.sim` (same laws, same
plant, no CAN) and writes tables (markdown and JSON) and PNG figures (matplotlib,
Agg backend).  ``hil compare`` and ``hil results`` are the command-line entries.
"""
