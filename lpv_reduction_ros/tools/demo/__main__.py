"""``python -m lpv_reduction_ros.tools.demo`` (what scripts/run-demo runs)."""

import sys

from . import main

sys.exit(main())
