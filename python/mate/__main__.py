"""``python -m mate`` runs the ``mate`` command."""

import sys

from mate.cli import main

sys.exit(main())
