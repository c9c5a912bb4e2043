"""``python -m fpm_guard``: the command line."""

import sys

from fpm_guard.cli import main

sys.exit(main())
