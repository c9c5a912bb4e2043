"""``fpm-guard trajectory``: every pose and every segment of a trajectory."""

from fpm_guard.cli import common
from fpm_guard.cli import poses as pose_files
from fpm_guard.cli.common import InputError

#: Most poses ``trajectory`` holds (about 2 kB each).
TRAJECTORY_LIMIT = 100_000


def cmd_trajectory(args, out):
    """Check every pose of a trajectory and every segment between them.

    Exit status 1 when a segment crosses or touches the locus (or a pose is
    singular), 0 when the whole trajectory is clear, 2 for bad input.
    """
    mech = common.load_mechanism(args)
    poses = []
    singular = 0
    for n, p, q in pose_files.read_poses(args.poses):
        if len(poses) >= TRAJECTORY_LIMIT:
            raise InputError(f'{args.poses}:{n}: more than '
                             f'{TRAJECTORY_LIMIT} poses (split the '
                             'trajectory)')
        where = f'{args.poses}:{n}'
        e = common.evaluate(mech, p, q, where)
        try:
            singular += not e.certain or e.rank < 6
        except (ValueError, ArithmeticError) as exc:
            raise InputError(f'{where}: {exc}') from None
        poses.append((n, p, q, e))
    if not poses:
        raise InputError(f'{args.poses}: no poses')
    crossing = 0
    worst = min(abs(e.det_normalized) for *_, e in poses)
    if not args.json:
        out.write(f'{"segment":>8} {"lines":>13}  {"min |det J_n|":>14}'
                  '  crossings (s)\n')
    for k, (a, b) in enumerate(zip(poses, poses[1:])):
        try:
            check = mech.segment((a[1], a[2]), (b[1], b[2]))
        except (ValueError, ArithmeticError) as e:
            raise InputError(f'{args.poses}:{a[0]}-{b[0]}: segment: {e}') \
                from None
        worst = min(worst, check.min_abs_det_normalized)
        crossing += check.crosses
        if args.json:
            row = dict(check.as_dict(), segment=k, lines=[a[0], b[0]])
            out.write(common.json_line(row))
        else:
            out.write(f'{k:>8} {a[0]:>6}-{b[0]:<6}  '
                      f'{check.min_abs_det_normalized:>14.6g}  '
                      + (' '.join(f'{s:.6f}' for s in check.crossings)
                         or '-') + '\n')
    summary = {'poses': len(poses), 'segments': len(poses) - 1,
               'crossing_segments': int(crossing),
               'singular_poses': int(singular),
               'min_abs_det_normalized': float(worst)}
    if args.json:
        out.write(common.json_line({'summary': summary}))
    else:
        out.write(f'{len(poses)} poses, {len(poses) - 1} segments: '
                  f'{crossing} cross det J = 0, {singular} singular poses; '
                  f'min |det J_n| {worst:.6g}\n')
    return 1 if crossing or singular else 0


#: This command's lines of the ``--help`` limits.
LIMITS = f"""                   trajectory holds at most {TRAJECTORY_LIMIT:,} poses"""


def register(command):
    """Add ``trajectory`` to the command line."""
    p = command('trajectory', 'check a trajectory, segments included')
    p.add_argument('--poses', metavar='FILE', required=True,
                   help=f'{pose_files.POSES_HELP}, in order; at most '
                   f'{TRAJECTORY_LIMIT:,} poses')
    p.set_defaults(func=cmd_trajectory)
