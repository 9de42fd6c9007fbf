"""``python -m cellase`` runs the ``cellase`` command."""

import sys

from .cli import main

sys.exit(main())
