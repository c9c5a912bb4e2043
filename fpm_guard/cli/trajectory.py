"""``fpm-guard trajectory``: every pose and every segment of a trajectory.

Read in chunks and checked in batches (:mod:`fpm_guard.core.batch`): each
pose is evaluated as :meth:`Mechanism.evaluate` does, each segment is
proved clear by the batched box certificate or else by
:meth:`Mechanism.check_step` (the exact sign test), and only the segments
that cross or touch ``det J = 0`` are reported, with
:meth:`Mechanism.segment`'s figures.

With limits in the geometry, every segment is also checked against them:
in bulk where :meth:`Limits.clear_many` proves it inside, else by
:meth:`Limits.check_segment` (exact, every crossing listed).  A segment
that leaves the limits (or is not proved inside them) is reported too,
and every reported segment carries ``executable_fraction`` (a certified
lower bound of the largest ``s`` with ``[0, s]`` inside the limits),
``stopped_by`` and ``limit_crossings``; poses outside the limits are
counted.  Without limits the output is unchanged.
"""

from fpm_guard.cli import common
from fpm_guard.cli import poses as pose_files
from fpm_guard.cli import progress
from fpm_guard.cli.common import InputError


def _pose(chunk_ev, i):
    return {'position': chunk_ev.raw_t[i].tolist(),
            'orientation': chunk_ev.raw_q[i].tolist()}


def cmd_trajectory(args, out):
    """Check every pose of a trajectory and every segment between them.

    Exit status 1 when a segment crosses or touches the locus (or a pose is
    singular), 0 when the whole trajectory is clear, 2 for bad input.
    """
    with common.no_cycle_collection():     # many small lists per chunk
        return _trajectory(args, out)


def _trajectory(args, out):
    """Do :func:`cmd_trajectory` (the cyclic GC paused)."""
    import numpy as np

    from fpm_guard.core import batch
    mech = common.load_mechanism(args)
    limits = common.limits_of(mech)
    count = crossing = singular = leaving = outside = 0
    worst = np.inf
    first_singular = None
    prev = None                # (line, ends (6,), fields, pose) of the last
    if not args.json:
        out.write(f'{"segment":>8} {"lines":>13}  {"status":<9}'
                  f'{"min |det J_n|":>14}  '
                  + ('executable  limits  ' if limits is not None else '')
                  + 'crossings (s)\n')
    bar = progress.Bar(args, pose_files.file_size(args.poses), 'poses')
    for chunk in pose_files.read_chunks(args.poses):
        ev = batch.evaluate(mech, chunk.positions, chunk.orientations)
        if ev.errors:
            i = min(ev.errors)
            raise InputError(f'{args.poses}:{chunk.lines[i]}: '
                             f'{ev.errors[i]}')
        n = len(ev)
        sure = batch.rank_six(ev, np.arange(n))
        for i in np.flatnonzero(~sure | ~ev.certain).tolist():
            e = ev.pose_evaluation(i)
            try:
                bad = not e.certain or e.rank < 6
            except (ValueError, ArithmeticError) as exc:
                raise InputError(f'{args.poses}:{chunk.lines[i]}: {exc}') \
                    from None
            if bad:
                singular += 1
                if first_singular is None:
                    first_singular = int(chunk.lines[i])
        worst = min(worst, float(np.min(np.abs(ev.det_normalized))))
        v = batch.ends(ev)
        if prev is not None:
            v0 = np.concatenate([prev[1][None], v[:-1]])
            lines0 = np.concatenate([[prev[0]], chunk.lines[:-1]])
        else:
            v0, lines0 = v[:-1], chunk.lines[:-1]
        v1 = v if prev is not None else v[1:]
        b = np.arange(n) if prev is not None else np.arange(1, n)
        slopes = batch.step_slopes(mech, v0, v1)
        joined = batch._Joined(ev, prev[2] if prev is not None else None)
        clear = joined.certified(b - 1, b, slopes)
        inside = np.ones(len(b), dtype=bool)
        if limits is not None:
            inside = batch.clear_many(limits, v0[:, :3], v0[:, 3:],
                                      v1[:, :3], v1[:, 3:])
            outside += _outside(limits, ev, b, inside)
        for k in np.flatnonzero(~clear | ~inside).tolist():
            j = int(b[k])
            start = prev[3] if j == 0 else ev.pose_evaluation(j - 1)
            end = ev.pose_evaluation(j)
            where = f'{args.poses}:{lines0[k]}-{chunk.lines[j]}'
            crosses, lim = False, None
            try:
                if not clear[k]:
                    check = mech.check_step(start, end, first_only=False)
                    crosses = not check.clear
                if not inside[k]:
                    lim = limits.check_segment(start.t, start.x, end.t,
                                               end.x, first_only=False)
                    if lim.admissible:
                        lim = None
                if crosses or lim is not None:
                    seg = mech.segment((start.t, start.q), (end.t, end.q))
                    crosses = crosses and seg.crosses
            except (ValueError, ArithmeticError) as e:
                raise InputError(f'{where}: segment: {e}') from None
            if not crosses and lim is None:
                continue
            crossing += crosses
            leaving += lim is not None
            index = count + j - 1
            a = prev[4] if j == 0 else _pose(ev, j - 1)
            row = dict(seg.as_dict(), segment=index,
                       lines=[int(lines0[k]), int(chunk.lines[j])],
                       start=a, end=_pose(ev, j))
            if limits is not None:
                row.update(_limit_fields(lim))
            worst = min(worst, seg.min_abs_det_normalized)
            if args.json:
                out.write(common.json_line(row))
            else:
                out.write(_text_row(index, row, seg, limits is not None))
        count += n
        prev = (int(chunk.lines[-1]), v[-1], batch._fields(ev, n - 1),
                ev.pose_evaluation(n - 1), _pose(ev, n - 1))
        bar.update(n, chunk)
    bar.close()
    if not count:
        raise InputError(f'{args.poses}: no poses')
    summary = {'poses': count, 'segments': count - 1,
               'crossing_segments': int(crossing),
               'singular_poses': int(singular),
               'first_singular_line': first_singular,
               'min_abs_det_normalized': float(worst)}
    if limits is not None:
        summary['limit_segments'] = int(leaving)
        summary['limit_poses'] = int(outside)
    if args.json:
        out.write(common.json_line({'summary': summary}))
    else:
        out.write(f'{count} poses, {count - 1} segments: '
                  f'{crossing} cross det J = 0, {singular} singular poses'
                  + (f', {leaving} leave the limits, {outside} poses '
                     'outside them' if limits is not None else '')
                  + f'; min |det J_n| {worst:.6g}\n')
    return 1 if crossing or singular or leaving or outside else 0


def _outside(limits, ev, b, inside):
    """Count the poses of a chunk that are not proved inside the limits.

    ``inside[k]``: the segment ending at row ``b[k]`` (from row
    ``b[k] - 1``, -1 the previous chunk's last) is proved inside by
    :meth:`Limits.clear_many`; its test is the pose's at both ends with
    more slack, so both ends are proved too.  The other poses are asked
    by :meth:`Limits.clear_many` at the pose, then by
    :meth:`Limits.violations`.
    """
    import numpy as np
    clear = np.zeros(len(ev), dtype=bool)
    clear[b[inside]] = True
    starts = b[inside] - 1
    clear[starts[starts >= 0]] = True
    rest = np.flatnonzero(~clear)
    if rest.size:
        clear[rest] = limits.clear_many(ev.t[rest], ev.x[rest])
    return sum(bool(limits.violations(tuple(ev.t[i].tolist()),
                                      tuple(ev.x[i].tolist())))
               for i in np.flatnonzero(~clear).tolist())


def _limit_fields(lim):
    """Return the limits' fields of a reported segment (None: inside)."""
    if lim is None:
        return {'executable_fraction': 1.0, 'stopped_by': None,
                'limit_crossings': []}
    d = lim.as_dict()
    return {'executable_fraction': d['executable_fraction'],
            'stopped_by': d['stopped_by'] or d['reason'],
            'limit_crossings': d['limit_crossings']}


def _text_row(index, row, seg, with_limits):
    """One line of the text table."""
    places = list(seg.crossings) + list(seg.touches)
    text = (f'{index:>8} {row["lines"][0]:>6}-{row["lines"][1]:<6}  '
            f'{seg.status:<9}{seg.min_abs_det_normalized:>14.6g}  ')
    if with_limits:
        codes = sorted({c['code'] for c in row['limit_crossings']}) or (
            [row['stopped_by']] if row['stopped_by'] else [])
        text += (f'{row["executable_fraction"]:<10.6f}  '
                 f'{",".join(codes) or "-"}  ')
    return text + (' '.join(f'{s:.6f}' for s in sorted(places))
                   or '-') + '\n'


def register(command):
    """Add ``trajectory`` to the command line."""
    p = command('trajectory', 'check a trajectory, segments included')
    p.add_argument('--poses', metavar='FILE', required=True,
                   help=f'{pose_files.POSES_HELP}, in order')
    progress.add_argument(p)
    p.set_defaults(func=cmd_trajectory)
