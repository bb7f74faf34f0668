"""``python -m labrig``: the ``labrig`` command (see :mod:`labrig.cli`)."""

import sys

from labrig.cli import main

sys.exit(main())
