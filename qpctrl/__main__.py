"""``python -m qpctrl``: the same as the ``qpctrl`` command."""

import sys

from .cli import main

sys.exit(main())
