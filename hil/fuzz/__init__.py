"""Fuzzing the rig's receive side: mutated frames through both nodes (:mod:`hil.fuzz.rig`, ``hil fuzz``)
and coverage-guided fuzzing of the receive path with atheris (:mod:`hil.fuzz.receive_target`).

:mod:`hil.fuzz.frames` makes the frames; nothing here sends a frame off the process.
"""
