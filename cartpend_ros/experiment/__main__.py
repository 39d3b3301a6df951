"""``python -m cartpend_ros.experiment [OUTPUT] [--check]``: write or check docs/parameters.md."""

import sys

from cartpend_ros.experiment.docs import main

sys.exit(main())
