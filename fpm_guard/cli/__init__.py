"""``fpm-guard``: check poses and segments, export the polynomial.

No ROS here: the command line stands on the core (numpy only) and reads
bags with rosbags, a pure-Python reader, where it is installed.

Every command takes ``--geometry FILE`` (default: the bundled demo hexapod)
and ``--json``.  Errors print one line ``fpm-guard: error: ...`` on stderr
and exit with status 2; there is never a traceback, whatever the input
(:func:`main` turns anything unforeseen into one line naming its type).
What a user can ask for is bounded (:func:`limits`, shown by ``--help``).

One module per command (:data:`COMMANDS`): each has ``register(command)``,
which adds its subparser (``command(name, summary)`` gives one with
``--geometry`` and ``--json``) and sets ``func(args, out)``, returning the
exit status; it may add lines to the ``--help`` limits (``LIMITS``).
"""

import os

# One BLAS thread unless the user asks for more (before numpy is loaded):
# the batched paths make many small matrix products, and OpenBLAS threads
# spinning between them made `fk --lengths-file` 2-7x slower on a loaded
# 2-core machine (docs/performance.md).  Set OPENBLAS_NUM_THREADS to
# override.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import argparse  # noqa: E402, I100
import importlib  # noqa: E402
import sys  # noqa: E402

from fpm_guard.cli import common  # noqa: E402
from fpm_guard.cli import poses  # noqa: E402
from fpm_guard.core.loading import GEOMETRY_FILE_LIMIT  # noqa: E402

#: The commands, in the order of ``--help``: modules of this package.
COMMANDS = ('check', 'segment', 'trajectory', 'locus', 'bag', 'polynomial',
            'info', 'certify', 'fk')

_GEOMETRY_LIMITS = f"""\
  geometry files   UTF-8 YAML, at most {GEOMETRY_FILE_LIMIT:,} bytes;
                   |coordinate| <= 1e6 m, joint centres spread over at
                   least 1e-6 m, characteristic_length 1e-6 to 1e6 times
                   the mechanism's size"""

_POSITION_LIMITS = """\
  positions        within 1e6 mechanism sizes of the base (the core's
                   range)"""


def _modules():
    for name in COMMANDS:
        try:
            yield importlib.import_module(f'fpm_guard.cli.{name}')
        except ModuleNotFoundError as e:
            if e.name != f'fpm_guard.cli.{name}':   # not being written yet
                raise


def limits(modules):
    """Return the ``--help`` text of what a user can ask for."""
    lines = ['limits:', _GEOMETRY_LIMITS, poses.LIMITS]
    lines += [m.LIMITS for m in modules if hasattr(m, 'LIMITS')]
    lines.append(_POSITION_LIMITS)
    return '\n'.join(lines)


def build_parser():
    """Build the argument parser (exposed for documentation and tests)."""
    modules = list(_modules())
    epilog = limits(modules)
    shared = common.Parser(add_help=False)
    shared.add_argument('--geometry', metavar='FILE', default=None,
                        help='geometry YAML, at most '
                        f'{GEOMETRY_FILE_LIMIT:,} bytes (default: bundled '
                        'demo hexapod)')
    shared.add_argument('--json', action='store_true',
                        help='print JSON only on stdout')
    parser = common.Parser(
        prog='fpm-guard', description='Singularity checks for Gough-Stewart '
        'platforms and their m-n variants.', epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest='command', metavar='COMMAND',
                                parser_class=common.Parser)
    sub.required = True

    def command(name, summary):
        return sub.add_parser(
            name, parents=[shared], help=summary, description=summary,
            epilog=epilog,
            formatter_class=argparse.RawDescriptionHelpFormatter)

    for module in modules:
        module.register(command)
    return parser


_PARSER = []


def _parser():
    """Return the parser, built once per process (parsing leaves it as is)."""
    if not _PARSER:
        _PARSER.append(build_parser())
    return _PARSER[0]


def _one_line(message, limit=2000):
    """``message`` as one printable line: control characters escaped."""
    text = ''.join(c if c.isprintable() else
                   c.encode('unicode_escape').decode('ascii')
                   for c in str(message))
    return text if len(text) <= limit else text[:limit] + '...'


class _Output:
    """``out`` that never fails on text it cannot encode (paths, names)."""

    def __init__(self, out):
        self.out = out

    def write(self, text):
        if not text.isascii():
            text = text.encode('utf-8', 'backslashreplace').decode('utf-8')
        return self.out.write(text)


def _fail(message):
    sys.stderr.write(f'fpm-guard: error: {_one_line(message)}\n')
    return 2


def _quiet_stdout():
    """After a broken pipe: point stdout at /dev/null (no second error)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def main(argv=None, out=None):
    """Entry point; returns the exit status.

    Bad input is one line ``fpm-guard: error: ...`` on stderr and status 2,
    and so is anything unforeseen (with the exception's type): never a
    traceback.
    """
    out = sys.stdout if out is None else out
    try:
        argv = sys.argv[1:] if argv is None else list(argv)
        args = _parser().parse_args(common.protect_negative_numbers(argv))
        return args.func(args, _Output(out))
    except common.InputError as e:
        return _fail(e)
    except BrokenPipeError:
        if out is sys.stdout:
            _quiet_stdout()
        return 0
    except KeyboardInterrupt:
        sys.stderr.write('fpm-guard: interrupted\n')
        return 130
    except RecursionError:
        return _fail('input nested too deeply (RecursionError)')
    except MemoryError:
        return _fail('out of memory (MemoryError): the input asks for more '
                     'than this machine has')
    except Exception as e:  # noqa: BLE001 - last resort: one line, no trace
        return _fail(f'internal error ({type(e).__name__}): {e}')
