"""``python -m mate`` runs the ``mate`` command."""

import sys

from mate.cli.app import main

sys.exit(main())
