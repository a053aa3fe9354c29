import pytest

from hil.wire.codec import FrameCodec


@pytest.fixture
def codec() -> FrameCodec:
    return FrameCodec()


@pytest.fixture
def peer() -> FrameCodec:
    """A second node's codec (its own counters), to receive what ``codec`` sends."""
    return FrameCodec()
