"""``python -m fpm_guard.ros``: the guard node (as ``ros2 run fpm_guard guard``)."""

import sys

from fpm_guard.ros.start import main

sys.exit(main())
