"""``python -m mpigran VERB ...``: the command line (see ``mpigran.cli``)."""

import sys

from .cli import main

sys.exit(main())
