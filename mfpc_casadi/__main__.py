"""``python -m mfpc_casadi`` runs the command-line interface."""

import sys

from mfpc_casadi.cli import main

sys.exit(main())
