"""``python -m c3bf`` runs the command line."""

import sys

from c3bf.cli import main

sys.exit(main())
