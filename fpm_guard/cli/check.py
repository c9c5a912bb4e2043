"""``fpm-guard check``: evaluate one pose or a file of poses."""

from fpm_guard.cli import common
from fpm_guard.cli import poses as pose_files
from fpm_guard.cli.common import InputError


def register(command):
    """Add ``check`` to the command line."""
    p = command('check', 'evaluate poses')
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument('--pose', nargs=7, type=common.number, metavar='V',
                   help=common.POSE_HELP)
    g.add_argument('--poses', metavar='FILE', help=pose_files.POSES_HELP)
    p.set_defaults(func=cmd_check)


def cmd_check(args, out):
    """Evaluate one pose or a file of poses."""
    mech = common.load_mechanism(args)
    if args.pose is not None:
        items = [('--pose', *common.pose(args.pose))]
    else:
        items = ((f'{args.poses}:{n}', p, q) for n, p, q in
                 pose_files.read_poses(args.poses))
    count = 0
    for where, position, orientation in items:
        count += 1
        result = common.evaluate(mech, position, orientation, where, fields=True)
        if args.json:
            out.write(common.json_line(result))
            continue
        out.write(f'pose {where}: position {result["position"]}, '
                  f'orientation {result["orientation"]}\n')
        for key in ('det_j', 'det_normalized', 'distance', 'polynomial'):
            out.write(f'  {key:<16}{common.fmt(result[key])}\n')
        for key in ('gradient', 'rodrigues', 'leg_lengths'):
            out.write(f'  {key:<16}' + ' '.join(common.fmt(v) for v in result[key])
                      + '\n')
        out.write(f'  {"type":<16}{result["mechanism_type"]}\n'
                  f'  {"rank":<16}{result["rank"]}\n'
                  f'  {"conditions":<16}'
                  f'{", ".join(result["conditions"]) or "none"}\n')
        if result['twist'] is not None:
            out.write(f'  {"twist":<16}'
                      + ' '.join(common.fmt(v) for v in result['twist']) + '\n')
    if not count:
        raise InputError(f'{args.poses}: no poses')
    return 0
