"""The plant emulator: three nonlinear EHAs and the shared rudder, as a CAN node."""
