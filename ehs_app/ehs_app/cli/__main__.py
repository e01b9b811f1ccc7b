"""``python -m ehs_app.cli``: what ``./ehs`` runs."""
import sys

from ehs_app.cli import main

sys.exit(main())
