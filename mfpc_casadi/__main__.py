"""``python -m mfpc_casadi`` runs the command-line interface."""

import sys

from .cli import main

sys.exit(main())
