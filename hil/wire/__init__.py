"""The wire: CAN database, end-to-end protection, codec, schedule, bus load and bus factory.

Everything that knows about frame layouts reads them from the DBC (``dbc/rudder_hil.dbc``)
through :func:`hil.wire.database.load_database`; no layout is written down anywhere else.
"""

from hil.wire.codec import EncodeRangeError, FrameCodec, RxResult, RxStatus, UnknownMessageError
from hil.wire.database import DatabaseError, dbc_path, load_database

__all__ = [
    "DatabaseError",
    "EncodeRangeError",
    "FrameCodec",
    "RxResult",
    "RxStatus",
    "UnknownMessageError",
    "dbc_path",
    "load_database",
]
