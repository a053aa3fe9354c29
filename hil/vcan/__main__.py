"""``python -m hil.vcan check|setup|run``: the same as ``hil vcan ...``, without the ``hil`` entry point."""

from __future__ import annotations

import sys

from hil.cli.vcan import main

if __name__ == "__main__":
    sys.exit(main())
