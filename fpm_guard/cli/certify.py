"""``fpm-guard certify`` and ``fpm-guard workspace``: certified regions.

Exit status: 0 when the region (``certify``) or some cube (``workspace``)
is certified singularity-free, 1 when singular or undecided, 2 for bad
input.
"""

import argparse

from fpm_guard.cli import common
from fpm_guard.cli.common import InputError
from fpm_guard.core.certify import certify
from fpm_guard.core.certify import DEFAULT_MAX_BOXES
from fpm_guard.core.certify import DEFAULT_REFINE
from fpm_guard.core.certify import workspace

#: Largest ``--max-boxes`` and ``--refine`` (memory stays bounded by the
#: depth; this bounds the time).
BOX_LIMIT = 10_000_000

#: Largest ``--time-budget``, seconds.
TIME_LIMIT = 86_400.0

#: This command's lines of the ``--help`` limits.
LIMITS = f"""\
  certify          --rotation-max in (0, 180) deg, --max-boxes and
                   --refine at most {BOX_LIMIT:,}, --time-budget at most
                   {TIME_LIMIT:g} s"""


def _count(text, minimum=1):
    text = text.strip()
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'expected an integer, got {common.brief(text)}') from None
    if not minimum <= value <= BOX_LIMIT:
        raise argparse.ArgumentTypeError(
            f'expected an integer from {minimum} to {BOX_LIMIT:,}, got '
            f'{common.brief(text)}')
    return value


def _refine_count(text):
    return _count(text, minimum=0)


def _seconds(text):
    value = common.number(text)
    if not 0.0 < value <= TIME_LIMIT:
        raise argparse.ArgumentTypeError(
            f'expected seconds in (0, {TIME_LIMIT:g}], got '
            f'{common.brief(text)}')
    return value


def _budget_arguments(p):
    p.add_argument('--max-boxes', type=_count, default=DEFAULT_MAX_BOXES,
                   metavar='N', help='boxes examined before the answer is '
                   f'undecided (default {DEFAULT_MAX_BOXES})')
    p.add_argument('--refine', type=_refine_count, default=DEFAULT_REFINE,
                   metavar='N', help='extra boxes spent raising the '
                   f'certified bound (default {DEFAULT_REFINE}; 0: none)')
    p.add_argument('--time-budget', type=_seconds, default=None,
                   metavar='S', help='seconds before the answer is '
                   'undecided (default: none)')


def register(command):
    """Add ``certify`` and ``workspace`` to the command line."""
    p = command('certify', 'prove a region of poses free of singularities, '
                'or show a singular pose in it')
    p.add_argument('--position-min', nargs=3, type=common.number,
                   required=True, metavar=('X', 'Y', 'Z'),
                   help='lower corner of the position box, metres')
    p.add_argument('--position-max', nargs=3, type=common.number,
                   required=True, metavar=('X', 'Y', 'Z'),
                   help='upper corner of the position box, metres')
    p.add_argument('--rotation-max', type=common.number, required=True,
                   metavar='DEG', help='every Rodrigues component from home '
                   'within tan(DEG/2): every rotation up to DEG, 0 < DEG < '
                   '180')
    _budget_arguments(p)
    p.set_defaults(func=run)
    w = command('workspace', 'largest certified cube of positions around a '
                'centre at a rotation range')
    w.add_argument('--rotation-max', type=common.number, required=True,
                   metavar='DEG', help='rotation range, 0 < DEG < 180')
    w.add_argument('--center', nargs=3, type=common.number, default=None,
                   metavar=('X', 'Y', 'Z'), help='centre of the cube, '
                   'metres (default: home)')
    w.add_argument('--tolerance', type=common.number, default=1e-3,
                   help='relative width of the final bisection bracket, in '
                   '(0, 1) (default 1e-3)')
    w.add_argument('--max-half-width', type=common.number, default=None,
                   metavar='A', help='largest half-width tried, metres '
                   '(default: 100 characteristic lengths)')
    _budget_arguments(w)
    w.set_defaults(func=run_workspace)


#: The core's field names as this command's options (for messages).
_OPTIONS = (('position_min, position_max', '--position-min, --position-max'),
            ('position_min', '--position-min'),
            ('position_max', '--position-max'),
            ('rotation_max_deg', '--rotation-max'),
            ('max_half_width', '--max-half-width'), ('center', '--center'),
            ('tolerance', '--tolerance'))


def _input_error(error):
    text = str(error)
    for field, option in _OPTIONS:
        if text.startswith(field + ':'):
            text = option + text[len(field):]
            break
    return InputError(text)


def _pose_text(pose):
    t = ' '.join(f'{v:.6g}' for v in pose['position'])
    q = ' '.join(f'{v:.6g}' for v in pose['orientation'])
    return f'position {t}, orientation {q}, det J_n {pose["det_normalized"]:.3g}'


def _report(result):
    """Return the text lines of a :class:`CertifyResult`."""
    lines = [f'result: {result.result} ({result.reason})']
    if result.certified:
        lines.append(f'sign of det J: {result.sign:+d}; |det J_n| >= '
                     f'{result.min_abs_det_normalized_bound:.6g} over the '
                     'region (certified, rounding included)')
    if result.witness is not None:
        lines.append('witness: ' + _pose_text(result.witness))
    if result.witness_pair is not None:
        plus, minus = result.witness_pair
        lines.append('det J > 0 at ' + _pose_text(plus))
        lines.append('det J < 0 at ' + _pose_text(minus))
    if result.result == 'undecided':
        lines.append(f'unresolved boxes: {result.unresolved}')
    if result.min_abs_det_normalized_sampled is not None:
        lines.append('smallest |det J_n| sampled: '
                     f'{result.min_abs_det_normalized_sampled:.6g} (no '
                     'proof)')
    lines.append(f'boxes {result.boxes}, depth {result.depth}, '
                 f'{result.seconds:.3f} s')
    return lines


def run(args, out):
    """Certify a region; exit 0 when certified, 1 otherwise."""
    mech = common.load_mechanism(args)
    try:
        result = certify(mech, args.position_min, args.position_max,
                         args.rotation_max, max_boxes=args.max_boxes,
                         time_budget=args.time_budget, refine=args.refine)
    except (ValueError, ArithmeticError) as e:
        raise _input_error(e) from None
    if args.json:
        out.write(common.json_line(result.as_dict()))
    else:
        out.write('\n'.join(_report(result)) + '\n')
    return 0 if result.certified else 1


def run_workspace(args, out):
    """Find the largest certified cube; exit 0 when one is certified."""
    mech = common.load_mechanism(args)
    try:
        result = workspace(mech, args.rotation_max, center=args.center,
                           max_boxes=args.max_boxes,
                           tolerance=args.tolerance,
                           max_half_width=args.max_half_width,
                           time_budget=args.time_budget, refine=args.refine)
    except (ValueError, ArithmeticError) as e:
        raise _input_error(e) from None
    if args.json:
        out.write(common.json_line(result.as_dict()))
    else:
        c = ' '.join(f'{v:.6g}' for v in result.center)
        out.write(f'centre {c}, rotation up to {result.rotation_max_deg:g} '
                  f'deg: half-width {result.half_width:.6g} m certified '
                  f'({result.reason})\n')
        if result.certificate is not None:
            out.write('certificate:\n' + ''.join(
                f'  {line}\n' for line in _report(result.certificate)))
        if result.limit is not None:
            out.write(f'not certified at half-width '
                      f'{result.limit_half_width:.6g} m:\n' + ''.join(
                          f'  {line}\n' for line in _report(result.limit)))
        out.write(f'{result.steps} certifications, {result.seconds:.3f} s\n')
    return 0 if result.certified and result.half_width > 0.0 else 1
