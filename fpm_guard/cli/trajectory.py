"""``fpm-guard trajectory``: every pose and every segment of a trajectory.

Read in chunks and checked in batches (:mod:`fpm_guard.core.batch`): each
pose is evaluated as :meth:`Mechanism.evaluate` does, each segment is
proved clear by the batched box certificate or else by
:meth:`Mechanism.check_step` (the exact sign test), and only the segments
that cross or touch ``det J = 0`` are reported, with
:meth:`Mechanism.segment`'s figures.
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
    import numpy as np

    from fpm_guard.core import batch
    mech = common.load_mechanism(args)
    count = crossing = singular = 0
    worst = np.inf
    first_singular = None
    prev = None                # (line, ends (6,), fields, pose) of the last
    if not args.json:
        out.write(f'{"segment":>8} {"lines":>13}  {"status":<9}'
                  f'{"min |det J_n|":>14}  crossings (s)\n')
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
        for k in np.flatnonzero(~clear).tolist():
            j = int(b[k])
            start = prev[3] if j == 0 else ev.pose_evaluation(j - 1)
            end = ev.pose_evaluation(j)
            try:
                check = mech.check_step(start, end, first_only=False)
            except (ValueError, ArithmeticError) as e:
                raise InputError(f'{args.poses}:{lines0[k]}-'
                                 f'{chunk.lines[j]}: segment: {e}') from None
            if check.clear:
                continue
            seg = mech.segment((start.t, start.q), (end.t, end.q))
            if not seg.crosses:
                continue
            crossing += 1
            index = count + j - 1
            a = prev[4] if j == 0 else _pose(ev, j - 1)
            row = dict(seg.as_dict(), segment=index,
                       lines=[int(lines0[k]), int(chunk.lines[j])],
                       start=a, end=_pose(ev, j))
            worst = min(worst, seg.min_abs_det_normalized)
            if args.json:
                out.write(common.json_line(row))
            else:
                places = list(seg.crossings) + list(seg.touches)
                out.write(f'{index:>8} {row["lines"][0]:>6}-'
                          f'{row["lines"][1]:<6}  {seg.status:<9}'
                          f'{seg.min_abs_det_normalized:>14.6g}  '
                          + (' '.join(f'{s:.6f}' for s in sorted(places))
                             or '-') + '\n')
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
    if args.json:
        out.write(common.json_line({'summary': summary}))
    else:
        out.write(f'{count} poses, {count - 1} segments: '
                  f'{crossing} cross det J = 0, {singular} singular poses; '
                  f'min |det J_n| {worst:.6g}\n')
    return 1 if crossing or singular else 0


def register(command):
    """Add ``trajectory`` to the command line."""
    p = command('trajectory', 'check a trajectory, segments included')
    p.add_argument('--poses', metavar='FILE', required=True,
                   help=f'{pose_files.POSES_HELP}, in order')
    progress.add_argument(p)
    p.set_defaults(func=cmd_trajectory)
