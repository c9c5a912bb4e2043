"""Entry point of the guard node, light enough to end cleanly on any signal.

``ros2 run fpm_guard guard`` and ``python -m fpm_guard.ros`` come here.
Importing rclpy, the messages and numpy takes a few tenths of a second;
a SIGINT then would print a ``KeyboardInterrupt`` traceback (exit 130)
and a SIGTERM would kill the process before rclpy installs its handlers.
Here both end the start-up quietly with status 0, as they do later.
"""

import os
import signal
import sys

# One BLAS thread unless the user asks for more (before numpy is loaded),
# as the command line: the node's linear algebra is a few small products
# a message, and OpenBLAS's threads cost more than they give (they spin
# after each product). A start that ends at a bad parameter took 0.72 s of
# CPU with them on this 2-core machine, 0.39 s without.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main(args=None):
    """Start the node; returns the exit status (0 after SIGINT or SIGTERM)."""
    # rclpy.init() installs its own handlers of both, which replace this.
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        from fpm_guard.ros.node import main as run
        return run(args)
    except KeyboardInterrupt:
        return 0


if __name__ == '__main__':
    sys.exit(main())
