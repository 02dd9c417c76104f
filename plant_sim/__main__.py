"""``python -m plant_sim`` is the ``plant-sim`` command."""

import sys

from plant_sim.cli import main

sys.exit(main())
