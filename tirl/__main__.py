"""``python -m tirl``: the ``tirl`` command (what the dashboard starts, with ``-I``)."""

import sys

from tirl.cli import main

sys.exit(main())
