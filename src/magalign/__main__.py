"""``python -m magalign``: the command line."""

import sys

from magalign.cli import main

sys.exit(main())
