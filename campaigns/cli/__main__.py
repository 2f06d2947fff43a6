"""``python -m campaigns.cli`` = ``sfrj``."""

import sys

from . import main

sys.exit(main())
