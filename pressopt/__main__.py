"""``python -m pressopt``: the ``pressopt`` command (see :mod:`pressopt.cli`)."""

import sys

from pressopt.cli import main

sys.exit(main())
