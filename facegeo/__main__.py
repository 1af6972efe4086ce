"""``python -m facegeo``: the ``facegeo`` command (:func:`facegeo.cli.main`)."""

import sys

from .cli import main

sys.exit(main())
