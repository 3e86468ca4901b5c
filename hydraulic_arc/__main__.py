"""Run ``python -m hydraulic_arc VERB``."""

import sys

from hydraulic_arc.cli import main

sys.exit(main())
