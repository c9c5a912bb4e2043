"""Progress bars on stderr for the long commands (``--quiet`` silences them).

A bar appears only when stderr is a terminal, tqdm is installed and the
work has lasted more than :data:`DELAY` seconds; output on stdout is never
touched.
"""

import sys
import time

#: Seconds of work before a bar appears.
DELAY = 2.0


def add_argument(parser):
    """Add ``--quiet`` to a command."""
    parser.add_argument('--quiet', action='store_true',
                        help='no progress bar on stderr')


class Bar:
    """A progress bar over bytes of a file (chunks report their lines)."""

    def __init__(self, args, total=None, unit='poses'):
        self.total = total
        self.unit = unit
        self.start = time.monotonic()
        self.done = 0
        self.bar = None
        self.enabled = not getattr(args, 'quiet', False) and _terminal()

    def update(self, count, chunk=None, fraction=None):
        """Record ``count`` more items (``fraction`` of the work done)."""
        self.done += count
        if not self.enabled:
            return
        if self.bar is None:
            if time.monotonic() - self.start < DELAY:
                return
            try:
                from tqdm import tqdm
            except ImportError:
                self.enabled = False
                return
            self.bar = tqdm(total=None, unit=f' {self.unit}',
                            unit_scale=True, file=sys.stderr, leave=False,
                            dynamic_ncols=True)
            self.bar.update(self.done - count)
        self.bar.update(count)

    def close(self):
        """Remove the bar."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _terminal():
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False
