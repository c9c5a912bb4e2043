"""``fpm-guard polynomial``: export the singularity polynomial."""

from fpm_guard.cli import common
from fpm_guard.cli.common import InputError


def register(command):
    """Add ``polynomial`` to the command line."""
    p = command('polynomial', 'export the singularity polynomial')
    p.add_argument('--tolerance', type=common.number, default=1e-12,
                   help='drop terms below this fraction of the largest '
                   'coefficient, 0 to 1 (default 1e-12: round-off)')
    p.set_defaults(func=cmd_polynomial)


def cmd_polynomial(args, out):
    """Export the singularity polynomial's terms."""
    if not 0.0 <= args.tolerance < 1.0:
        raise InputError(f'--tolerance must be in [0, 1), got '
                         f'{args.tolerance:g}')
    mech = common.load_mechanism(args)
    terms = mech.polynomial.terms(args.tolerance)
    result = {'variables': ['t1', 't2', 't3', 'x1', 'x2', 'x3'],
              'terms': [{'exponents': [int(e) for e in exps],
                         'coefficient': float(c)} for exps, c in terms],
              'degrees': {'position': 3, 'rodrigues': 6, 'total': 9},
              'count': len(terms)}
    if args.json:
        out.write(common.json_line(result))
        return 0
    out.write(f'# N(t, x) = (1 + x.x)^3 det J for {mech.name}: '
              f'{len(terms)} terms\n# t1 t2 t3 x1 x2 x3  coefficient\n')
    for exps, c in terms:
        out.write(' '.join(f'{int(e):2d}' for e in exps) + f'  {c:.17g}\n')
    return 0
