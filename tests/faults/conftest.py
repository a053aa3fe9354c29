"""The in-process rig of tests/runtime (controller and emulator nodes on python-can's virtual bus)."""

from tests.runtime.conftest import rigs as rigs  # the fixture, shared
