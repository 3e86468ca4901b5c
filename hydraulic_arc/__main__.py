"""Run ``python -m hydraulic_arc VERB``."""

import sys

from hydraulic_arc.tools.cli import main

sys.exit(main())
