"""Entry point of the guard node, light enough to end cleanly on any signal.

``ros2 run fpm_guard guard`` and ``python -m fpm_guard.ros`` come here.
Importing rclpy, the messages and numpy takes a few tenths of a second;
a SIGINT then would print a ``KeyboardInterrupt`` traceback (exit 130)
and a SIGTERM would kill the process before rclpy installs its handlers.
Here both end the start-up quietly with status 0, as they do later.

While the imports run, a signal is only noted and acted on once they
are done: an exception raised inside a C extension's initialisation
(numpy's, rclpy's pybind11 module) comes out as an ``ImportError`` with
a traceback, whatever it was, so none may be raised there.  The imports
take a few tenths of a second; an import that hung would hold every
Ctrl-C until it ended (SIGQUIT or SIGKILL end it).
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


_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def _load(noted):
    """Import the node with SIGINT and SIGTERM noted in ``noted``, not raised."""
    def note(signum, frame):
        noted.append(signum)
    for s in _SIGNALS:
        signal.signal(s, note)
    try:
        from fpm_guard.ros.node import main as run
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, _interrupt)
    return run


def main(args=None):
    """Start the node; returns the exit status (0 after SIGINT or SIGTERM)."""
    noted = []
    try:
        run = _load(noted)
        if noted:
            return 0
        # rclpy.init() installs its own handlers of both, which replace
        # the raising ones that _load puts back.
        return run(args)
    except KeyboardInterrupt:
        return 0


if __name__ == '__main__':
    sys.exit(main())
