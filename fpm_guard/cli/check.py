"""``fpm-guard check``: evaluate one pose or a file of poses.

Poses are read in chunks and evaluated in batches
(:mod:`fpm_guard.core.batch`): the same figures as
:meth:`PoseEvaluation.as_dict` pose by pose (``det_j``,
``det_normalized``, ``polynomial``, ``polynomial_error`` and ``certain``
bit for bit; the gradient, the distance and the smallest singular value
to rounding), and the classification of :func:`classify` itself for every
pose that its batched screen cannot call plain (rank 6, no condition).

With limits in the geometry (``limits:``), every pose also gets
``limits``: the limits not proved at the pose, ``{code, value, bound}``
(:meth:`Limits.violations`; empty when the pose is inside every limit),
found in bulk where :meth:`Limits.clear_many` proves the pose inside.
Without limits the output is unchanged.
"""

from fpm_guard.cli import common
from fpm_guard.cli import poses as pose_files
from fpm_guard.cli import progress
from fpm_guard.cli.common import InputError

#: Poses evaluated together (bounds the memory of the classification).
CHUNK = 1 << 14

#: Every field of a pose, in output order (``line``: only with --poses).
FIELDS = ('line', 'position', 'orientation', 'det_j', 'det_normalized',
          'distance', 'polynomial', 'polynomial_error', 'certain',
          'gradient', 'rodrigues', 'leg_lengths', 'limits',
          'mechanism_type', 'rank', 'min_singular_value', 'conditions',
          'twist')

#: CSV columns of the fields that are vectors.
COLUMNS = {
    'position': ('x', 'y', 'z'),
    'orientation': ('qx', 'qy', 'qz', 'qw'),
    'gradient': tuple(f'dN_d{v}'
                      for v in ('t1', 't2', 't3', 'x1', 'x2', 'x3')),
    'rodrigues': ('x1', 'x2', 'x3'),
    'leg_lengths': tuple(f'leg_{i}' for i in range(1, 7)),
    'twist': ('twist_vx', 'twist_vy', 'twist_vz', 'twist_wx', 'twist_wy',
              'twist_wz'),
}


def register(command):
    """Add ``check`` to the command line."""
    p = command('check', 'evaluate poses')
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument('--pose', nargs=7, type=common.number, metavar='V',
                   help=common.POSE_HELP)
    g.add_argument('--poses', metavar='FILE', help=pose_files.POSES_HELP)
    p.add_argument('--fields', metavar='LIST', type=_fields,
                   help='comma-separated fields to print (--json, --csv; '
                   'default all, limits only when the geometry has '
                   'limits): ' + ', '.join(FIELDS))
    p.add_argument('--csv', action='store_true',
                   help='print a CSV table (one row per pose, a header '
                   'first; vectors as one column per component)')
    progress.add_argument(p)
    p.set_defaults(func=cmd_check)


def _fields(text):
    import argparse
    names = [n.strip() for n in text.split(',') if n.strip()]
    bad = [n for n in names if n not in FIELDS]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f'unknown field {common.brief(bad[0]) if bad else "(none)"} '
            f'(fields: {", ".join(FIELDS)})')
    return [n for n in FIELDS if n in names]


def _dumps():
    """One line of strict JSON per dict: orjson when installed."""
    try:
        import orjson
    except ImportError:
        return common.json_line
    option = orjson.OPT_APPEND_NEWLINE

    def dumps(obj):
        return orjson.dumps(obj, option=option).decode()
    return dumps


def _limit_rows(limits, ev):
    """Return the violations of every pose of a chunk (lists of tuples).

    :meth:`Limits.clear_many` proves most poses inside at once (then
    :meth:`Limits.violations` finds nothing there either); the others are
    asked one by one.
    """
    import numpy as np
    out = [[] for _ in range(len(ev))]
    clear = limits.clear_many(ev.t, ev.x)
    for i in np.flatnonzero(~clear).tolist():
        out[i] = limits.violations(tuple(ev.t[i].tolist()),
                                   tuple(ev.x[i].tolist()))
    return out


def _rows(mech, ev, lines, path, limits=None):
    """Yield the field dicts of a chunk's poses, in order.

    With ``limits`` (a :class:`Limits`), each dict gets ``limits``: the
    :class:`Violation` tuples at the pose.
    """
    import numpy as np

    from fpm_guard.core import batch
    n = len(ev)
    found = _limit_rows(limits, ev) if limits is not None else None
    plain, sigma = batch.classify_screen(ev, np.arange(n))
    value, grad = mech.polynomial.value_and_gradient(ev.t, ev.x)
    length = mech.characteristic_length
    with np.errstate(all='ignore'):
        gt, gx = grad[:, :3], grad[:, 3:]
        norm = np.sqrt(np.einsum('ni,ni->n', gt, gt)
                       + np.einsum('ni,ni->n', gx, gx) / (length * length))
        distance = np.where(norm > 0.0, np.abs(ev.polynomial) / norm,
                            np.where(ev.polynomial == 0.0, 0.0, np.inf))
    kind = mech.mechanism_type
    cols = zip(ev.raw_t.tolist(), ev.q.tolist(), ev.det_j.tolist(),
               ev.det_normalized.tolist(), distance.tolist(),
               ev.polynomial.tolist(), ev.polynomial_error.tolist(),
               ev.certain.tolist(), grad.tolist(), ev.x.tolist(),
               ev.lengths.tolist(), sigma.tolist(), plain.tolist())
    for i, (t, q, dj, dn, di, po, pe, ce, gr, x, le, sv, pl) in \
            enumerate(cols):
        if pl:
            row = {'position': t, 'orientation': q, 'det_j': dj,
                   'det_normalized': dn, 'distance': di, 'polynomial': po,
                   'polynomial_error': pe, 'certain': ce, 'gradient': gr,
                   'rodrigues': x, 'leg_lengths': le,
                   'mechanism_type': kind, 'rank': 6,
                   'min_singular_value': sv, 'conditions': [],
                   'twist': None}
        else:
            e = ev.pose_evaluation(i)
            try:
                row = e.as_dict()
            except (ValueError, ArithmeticError) as exc:
                where = '--pose' if lines is None else f'{path}:{lines[i]}'
                raise InputError(f'{where}: {exc}') from None
            row['polynomial_error'] = e.polynomial_error
            row['certain'] = e.certain
        if lines is not None:
            row['line'] = lines[i]
        if found is not None:
            row['limits'] = found[i]
        yield row


def _text(where, result):
    out = [f'pose {where}: position {result["position"]}, '
           f'orientation {result["orientation"]}\n']
    for key in ('det_j', 'det_normalized', 'distance', 'polynomial'):
        out.append(f'  {key:<16}{common.fmt(result[key])}\n')
    for key in ('gradient', 'rodrigues', 'leg_lengths'):
        out.append(f'  {key:<16}' + ' '.join(common.fmt(v)
                                             for v in result[key]) + '\n')
    if 'limits' in result:
        out.append(f'  {"limits":<16}{common.limits_text(result["limits"])}'
                   '\n')
    out.append(f'  {"type":<16}{result["mechanism_type"]}\n'
               f'  {"rank":<16}{result["rank"]}\n'
               f'  {"certain":<16}{"yes" if result["certain"] else "no"}\n'
               f'  {"conditions":<16}'
               f'{", ".join(result["conditions"]) or "none"}\n')
    if result['twist'] is not None:
        out.append(f'  {"twist":<16}'
                   + ' '.join(common.fmt(v) for v in result['twist']) + '\n')
    return ''.join(out)


def _csv_header(fields):
    names = []
    for f in fields:
        names += COLUMNS.get(f, (f,))
    return ','.join(names) + '\n'


def _csv_cell(v):
    if v is None:
        return ''
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return repr(v) if v == v and abs(v) != float('inf') else ''
    return str(v)


def _csv_row(row, fields):
    cells = []
    for f in fields:
        v = row[f]
        if f in COLUMNS:
            cells += [''] * len(COLUMNS[f]) if v is None else \
                [_csv_cell(c) for c in v]
        elif f == 'conditions':
            cells.append(';'.join(v))
        elif f == 'limits':
            cells.append(';'.join(x.code for x in v))
        else:
            cells.append(_csv_cell(v))
    return ','.join(cells) + '\n'


def cmd_check(args, out):
    """Evaluate one pose or a file of poses."""
    import numpy as np

    from fpm_guard.core import batch
    mech = common.load_mechanism(args)
    if args.pose is not None:
        p, q = common.pose(args.pose)
        chunks = [pose_files.PoseChunk(None, np.array([p]), np.array([q]))]
    else:
        chunks = pose_files.read_chunks(args.poses, CHUNK)
    limits = common.limits_of(mech)
    fields = list(args.fields or FIELDS)
    if args.pose is not None and 'line' in fields:
        fields.remove('line')
    if limits is None and not args.fields:
        fields.remove('limits')          # no limits: the output as before
    if 'limits' not in fields:
        limits = None
    elif limits is None:                 # asked for, and there are none
        from fpm_guard.core.limits import Limits
        limits = Limits(mech.base_points, mech.platform_points)
    dumps = _dumps()
    if args.csv:
        out.write(_csv_header(fields))
    bar = progress.Bar(args)
    count = 0
    for chunk in chunks:
        ev = batch.evaluate(mech, chunk.positions, chunk.orientations)
        lines = None if chunk.lines is None else chunk.lines.tolist()
        error = None
        if ev.errors:
            stop = min(ev.errors)
            where = '--pose' if lines is None else f'{args.poses}:{lines[stop]}'
            error = f'{where}: {ev.errors[stop]}'
            ev = batch.evaluate(mech, chunk.positions[:stop],
                                chunk.orientations[:stop])
        text = []
        for row in _rows(mech, ev, lines, args.poses, limits):
            if args.csv:
                text.append(_csv_row(row, fields))
            elif args.json:
                if limits is not None:
                    row['limits'] = common.violation_dicts(row['limits'])
                text.append(dumps({f: row[f] for f in fields}))
            else:
                text.append(_text('--pose' if lines is None else
                                  f'{args.poses}:{row["line"]}', row))
        out.write(''.join(text))
        count += len(ev)
        if error is not None:
            raise InputError(error)
        bar.update(len(ev))
    bar.close()
    if not count:
        raise InputError(f'{args.poses}: no poses')
    return 0
