"""``fpm-guard segment``: the exact check of one straight segment.

With limits in the geometry, also every place where the segment leaves or
re-enters a limit (``limit_crossings``: code, ``s``, kind) and
``executable_fraction``, a certified lower bound of the largest ``s`` with
``[0, s]`` inside every limit (:meth:`Limits.check_segment`, every
crossing listed; the step limits measured from the start).  Without limits
the output is unchanged.
"""

from fpm_guard.cli import common
from fpm_guard.cli.common import InputError


def register(command):
    """Add ``segment`` to the command line."""
    p = command('segment', 'exact check of a straight segment')
    p.add_argument('--from', dest='start', nargs=7, type=common.number,
                   required=True, metavar='V', help=common.POSE_HELP)
    p.add_argument('--to', dest='end', nargs=7, type=common.number,
                   required=True, metavar='V', help=common.POSE_HELP)
    p.set_defaults(func=cmd_segment)


#: What each status of the segment check means (the guard's words).
SEGMENT_STATUS = {
    'clear': 'det J keeps one strict sign along the whole segment',
    'crossing': 'det J changes sign',
    'touch': 'det J touches 0, or comes within rounding error of it',
    'start': 'det J at the start cannot be told from 0',
    'end': 'det J at the end cannot be told from 0',
    'on_locus': 'the whole segment lies on det J = 0 as far as floating '
                'point can tell',
    'overflow': 'the check overflows floating point',
}


def cmd_segment(args, out):
    """Exact check of the straight segment between two poses."""
    mech = common.load_mechanism(args)
    # errors name the end
    start = common.evaluate(mech, *common.pose(args.start), '--from')
    end = common.evaluate(mech, *common.pose(args.end), '--to')
    limits = common.limits_of(mech)
    try:
        check = mech.segment(common.pose(args.start), common.pose(args.end))
        result = check.as_dict()
        if limits is not None:
            lim = limits.check_segment(start.t, start.x, end.t, end.x,
                                       first_only=False)
    except (ValueError, ArithmeticError) as e:
        raise InputError(f'segment: {e}') from None
    if limits is not None:
        extra = lim.as_dict()
        extra['limits_reason'] = extra.pop('reason')
        result.update(extra)
    if args.json:
        out.write(common.json_line(result))
        return 0
    out.write('crosses det J = 0: '
              + ('yes' if check.crosses else 'no') + '\n'
              + f'  status          {check.status} '
              f'({SEGMENT_STATUS[check.status]})\n')
    out.write('  crossings (s)   '
              + (' '.join(f'{s:.9f}' for s in check.crossings) or 'none')
              + '\n  touches (s)     '
              + (' '.join(f'{s:.9f}' for s in check.touches) or 'none')
              + '\n  min |det J_n|   ' + common.fmt(check.min_abs_det_normalized)
              + '\n  N(s) coefficients (low to high):\n    '
              + ' '.join(common.fmt(c) for c in check.coefficients) + '\n')
    if limits is not None:
        out.write(_limits_text(lim))
    return 0


def _limits_text(lim):
    """Return the limits' lines of the text output."""
    f = lim.executable_fraction
    why = ('' if lim.stopped_by is None and lim.reason is None
           else f' (stopped by {lim.stopped_by or lim.reason})')
    return ('inside the limits: ' + ('yes' if lim.admissible else 'no')
            + f'\n  executable      {f:.12g}{why}\n  limit crossings '
            + ('; '.join(f'{c.code} {c.kind} at s = {c.s:.12g}'
                         for c in lim.crossings) or 'none') + '\n')
