"""``python -m mate`` runs the ``mate`` command."""

import sys

from mate.cli.main import main

sys.exit(main())
