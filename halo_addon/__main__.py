"""``python -m halo_addon``: the command-line entry (see :mod:`halo_addon.core.cli`)."""

import sys

from .core.cli import main

sys.exit(main())
