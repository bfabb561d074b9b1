"""``python -m pressopt``: the ``pressopt`` command (see :mod:`pressopt.app.cli`)."""

import sys

from pressopt.app.cli import main

sys.exit(main())
