"""``fpm-guard fk``: the pose from measured leg lengths (forward kinematics)."""

import json
import math

from fpm_guard.cli import common
from fpm_guard.cli.common import InputError

#: Longest line of a lengths file, bytes (newline included).
LINE_LIMIT = 1 << 16

#: Poses solved together (and written out) at a time.
CHUNK = 4096

LENGTHS_HELP = ('CSV or JSON lines, six leg lengths a line (a JSON list, '
                'or {"lengths": [...]}), read in chunks, one output line '
                'a pose')

#: This module's lines of the ``--help`` limits.
LIMITS = f"""  lengths files    UTF-8 CSV or JSON lines, six lengths a line; lines at
                   most {LINE_LIMIT:,} bytes"""

_FIELDS = ('position', 'orientation', 'converged', 'iterations', 'residual',
           'det_normalized', 'condition', 'reason')


def register(command):
    """Add ``fk`` to the command line."""
    p = command('fk', 'forward kinematics: the pose from six leg lengths')
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument('--lengths', nargs=6, type=common.number, metavar='L',
                   help='six leg lengths, metres')
    g.add_argument('--lengths-file', metavar='FILE', help=LENGTHS_HELP)
    p.add_argument('--near', nargs=7, type=common.number, metavar='V',
                   help='start pose, ' + common.POSE_HELP
                   + ' (default: home); with --lengths-file, the pose '
                   'before the first line')
    p.set_defaults(func=run)


def _write(out, args, where, result):
    """One pose's answer, JSON or text."""
    if args.json:
        out.write(common.json_line(result))
        return
    if result['converged']:
        out.write(f'{where}: converged in {result["iterations"]} '
                  'iterations\n')
        out.write('  position        ' + ' '.join(
            common.fmt(v) for v in result['position']) + '\n')
        out.write('  orientation     ' + ' '.join(
            common.fmt(v) for v in result['orientation']) + '\n')
    else:
        out.write(f'{where}: not converged after {result["iterations"]} '
                  f'iterations: {result["reason"]}\n')
    for key in ('residual', 'det_normalized', 'condition'):
        v = result[key]
        out.write(f'  {key:<16}' + ('n/a' if v is None else common.fmt(v))
                  + '\n')


def _text(batch, where):
    """Return the text of :func:`_write` for every pose of a batch."""
    fmt = common.fmt
    condition = batch.condition.tolist()
    parts = []
    for i, (ok, it, res, det, cond, reason) in enumerate(zip(
            batch.converged.tolist(), batch.iterations.tolist(),
            batch.residual.tolist(), batch.det_normalized.tolist(),
            condition, batch.reason)):
        if ok:
            x, y, z = batch.position[i].tolist()
            a, b, c, d = batch.orientation[i].tolist()
            parts.append(f'{where[i]}: converged in {it} iterations\n'
                         f'  position        {fmt(x)} {fmt(y)} {fmt(z)}\n'
                         f'  orientation     {fmt(a)} {fmt(b)} {fmt(c)} '
                         f'{fmt(d)}\n')
        else:
            parts.append(f'{where[i]}: not converged after {it} '
                         f'iterations: {reason}\n')
        for key, v in (('residual', res), ('det_normalized', det),
                       ('condition', cond)):
            parts.append(f'  {key:<16}'
                         + (fmt(v) if math.isfinite(v) else 'n/a') + '\n')
    return ''.join(parts)


def _numbers(values, where):
    try:
        out = [float(v) for v in values]
    except (TypeError, ValueError):
        raise InputError(f'{where}: expected six leg lengths (numbers)') \
            from None
    except OverflowError:
        raise InputError(f'{where}: a number too large for a float') \
            from None
    if len(out) != 6:
        raise InputError(f'{where}: expected six leg lengths, got '
                         f'{len(out)}')
    return out


def _from_json(text, where):
    if text.count('[') + text.count('{') > 4:
        raise InputError(f'{where}: expected a JSON list of six lengths')
    try:
        obj = json.loads(text)
    except ValueError as e:
        raise InputError(f'{where}: invalid JSON: '
                         f'{getattr(e, "msg", None) or e}') from None
    if isinstance(obj, dict):
        obj = obj.get('lengths')
    if not isinstance(obj, list) or any(
            isinstance(v, bool) or not isinstance(v, (int, float))
            for v in obj):
        raise InputError(f'{where}: expected a JSON list of six lengths '
                         'or {"lengths": [...]}')
    return _numbers(obj, where)


def _from_csv(text, where, header_allowed):
    values = common.csv_numbers(text, where, header_allowed,
                                'six leg lengths')
    return None if values is None else _numbers(values, where)


def read_lengths(path):
    """Yield ``(line number, lengths)`` from a CSV or JSON-lines file.

    JSON when the first line that is neither blank nor a ``#`` comment
    starts with ``[`` or ``{``; a CSV file may start with a header.
    """
    try:
        f = open(path, 'rb')
    except OSError as e:
        raise InputError(f'{path}: cannot read: {e.strerror or e}') from None
    except ValueError as e:
        raise InputError(f'{common.brief(path)}: cannot read: {e}') from None
    with f:
        fmt = None
        number = 0
        first = True
        while True:
            try:
                raw = f.readline(LINE_LIMIT + 1)
            except OSError as e:
                raise InputError(f'{path}: cannot read: '
                                 f'{e.strerror or e}') from None
            if not raw:
                return
            number += 1
            where = f'{path}:{number}'
            if len(raw) > LINE_LIMIT:
                raise InputError(f'{where}: line longer than {LINE_LIMIT} '
                                 'bytes')
            try:
                text = raw.decode('utf-8-sig' if number == 1 else 'utf-8')
            except UnicodeDecodeError as e:
                raise InputError(f'{where}: not UTF-8 text (byte '
                                 f'0x{raw[e.start]:02x})') from None
            text = text.strip()
            if not text or text.startswith('#'):
                continue
            if fmt is None:
                fmt = 'json' if text[0] in '[{' else 'csv'
            values = (_from_json(text, where) if fmt == 'json'
                      else _from_csv(text, where, first))
            first = False
            if values is not None:
                yield number, values


def _near(mech, args):
    if args.near is None:
        return None
    try:
        mech.evaluate(*common.pose(args.near))
    except (ValueError, ArithmeticError) as e:
        raise InputError(f'--near: {e}') from None
    return common.pose(args.near)


def run(args, out):
    """Solve one set of lengths or a file of them; 1 if any fails."""
    from fpm_guard.core.forward import check_lengths
    from fpm_guard.core.forward import forward
    from fpm_guard.core.forward import forward_batch
    mech = common.load_mechanism(args)
    near = _near(mech, args)
    if args.lengths is not None:
        try:
            result = forward(mech, args.lengths, near=near)
            fields = result.as_dict()
        except (ValueError, ArithmeticError) as e:
            raise InputError(f'--lengths: {e}') from None
        _write(out, args, '--lengths', fields)
        return 0 if result.converged else 1
    status = 0
    count = 0
    chunk = []
    lines = read_lengths(args.lengths_file)
    while True:
        chunk.clear()
        for item in lines:
            chunk.append(item)
            if len(chunk) >= CHUNK:
                break
        if not chunk:
            break
        try:
            batch = forward_batch(mech, [v for _, v in chunk], near=near)
        except (ValueError, ArithmeticError) as e:
            # name the line: the first that check_lengths refuses
            for number, values in chunk:
                try:
                    check_lengths(mech, values)
                except ValueError as bad:
                    raise InputError(f'{args.lengths_file}:{number}: '
                                     f'{bad}') from None
            raise InputError(f'{args.lengths_file}: {e}') from None
        where = [f'{args.lengths_file}:{number}' for number, _ in chunk]
        if args.json:
            out.write(''.join(common.json_line(batch.as_dict(i))
                              for i in range(len(batch))))
        else:
            out.write(_text(batch, where))
        if not batch.converged.all():
            status = 1
        good = [i for i in range(len(batch)) if batch.converged[i]]
        if good:
            near = (batch.position[good[-1]].tolist(),
                    batch.orientation[good[-1]].tolist())
        count += len(chunk)
        if len(chunk) < CHUNK:
            break
    if not count:
        raise InputError(f'{args.lengths_file}: no leg lengths')
    return status
