"""``python -m wiros``: the same as the ``wiros`` command."""

import sys

from wiros.cli import main

sys.exit(main())
