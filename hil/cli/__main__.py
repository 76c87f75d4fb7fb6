"""``python -m hil.cli``: the ``fleet`` command."""

import sys

from hil.cli.main import main

sys.exit(main())
