"""Pose files: JSON lines or CSV, read line by line, bad lines as file:line."""

import json

from fpm_guard.cli import common
from fpm_guard.cli.common import InputError

#: Longest line of a pose file, bytes (newline included); files are read
#: in blocks of complete lines (:func:`read_chunks`).
POSE_LINE_LIMIT = 1 << 16


#: Deepest nesting of brackets in a JSON line (a pose nests 2 deep).
JSON_DEPTH_LIMIT = 16


def _json_depth(text):
    """Deepest nesting of ``[`` and ``{`` outside strings in a JSON text."""
    depth = deepest = 0
    in_string = escaped = False
    for c in text:
        if in_string:
            if escaped:
                escaped = False
            elif c == '\\':
                escaped = True
            elif c == '"':
                in_string = False
        elif c == '"':
            in_string = True
        elif c in '[{':
            depth += 1
            deepest = max(deepest, depth)
        elif c in ']}':
            depth -= 1
    return deepest


def _json_numbers(value, size, name):
    """``size`` JSON numbers as floats (not booleans, not strings)."""
    if not isinstance(value, list) or len(value) != size or any(
            isinstance(v, bool) or not isinstance(v, (int, float))
            for v in value):
        raise ValueError(f'{name}: expected a list of {size} numbers')
    try:
        return tuple(map(float, value))
    except OverflowError:
        raise ValueError(f'{name}: number too large for a float') from None


def _pose_from_json(text, where):
    """``(position, orientation)`` from one JSON line."""
    if (text.count('[') + text.count('{') > JSON_DEPTH_LIMIT
            and _json_depth(text) > JSON_DEPTH_LIMIT):
        raise InputError(f'{where}: JSON nested deeper than '
                         f'{JSON_DEPTH_LIMIT} levels')
    try:
        obj = json.loads(text)
    except RecursionError:
        raise InputError(f'{where}: JSON nested too deeply') from None
    except ValueError as e:          # JSONDecodeError, over 4300 digits
        raise InputError(f'{where}: invalid JSON: '
                         f'{getattr(e, "msg", None) or e}') from None
    try:
        if not isinstance(obj, dict):
            raise ValueError(f'a JSON {type(obj).__name__}')
        return (_json_numbers(obj.get('position'), 3, 'position'),
                _json_numbers(obj.get('orientation'), 4, 'orientation'))
    except ValueError as e:
        raise InputError(f'{where}: expected {{"position": [x, y, z], '
                         f'"orientation": [qx, qy, qz, qw]}}, got {e}') \
            from None


def _pose_from_csv(text, where, header_allowed):
    """``(position, orientation)`` from one CSV line, or None: a header."""
    values = common.csv_numbers(text, where, header_allowed,
                                '7 numbers (x,y,z,qx,qy,qz,qw)')
    if values is None:
        return None
    if len(values) != 7:
        raise InputError(f'{where}: expected 7 numbers (x,y,z,qx,qy,qz,qw), '
                         f'got {len(values)}')
    return common.pose(values)


#: Bytes read at a time after the first block (complete lines are parsed
#: together; memory stays bounded whatever the file's size).
BLOCK = 1 << 22

#: The first block, read line by line (format, header, comments).
FIRST_BLOCK = 1 << 16

#: Most poses in one chunk of :func:`read_chunks`.
CHUNK = 1 << 16

#: Bytes a block of plain numeric CSV may hold for the fast parser: digits,
#: signs, points, exponents, nan/inf/infinity, commas, spaces, newlines.
_NUMERIC = b'0123456789+-.eEnNaAiIfFtTyY, \n'


class PoseChunk:
    """Poses read together: line numbers (k,), positions (k, 3), quats (k, 4)."""

    def __init__(self, lines, positions, orientations):
        self.lines = lines
        self.positions = positions
        self.orientations = orientations

    def __len__(self):
        """Return the number of poses."""
        return len(self.lines)


def _open(path):
    try:
        return open(path, 'rb')
    except OSError as e:
        raise InputError(f'{path}: cannot read: {e.strerror or e}') from None
    except ValueError as e:              # e.g. a NUL in the name
        raise InputError(f'{common.brief(path)}: cannot read: {e}') from None


class _LineReader:
    """The per-line rules (format, header, comments, limits, messages)."""

    def __init__(self, path):
        self.path = path
        self.fmt = None
        self.first = False

    def pose(self, raw, number):
        """``(position, orientation)`` of one line, or None (skipped)."""
        where = f'{self.path}:{number}'
        if len(raw) > POSE_LINE_LIMIT:
            raise InputError(f'{where}: line longer than '
                             f'{POSE_LINE_LIMIT} bytes')
        try:
            text = raw.decode('utf-8-sig' if number == 1 else 'utf-8')
        except UnicodeDecodeError as e:
            raise InputError(f'{where}: not UTF-8 text (byte '
                             f'0x{raw[e.start]:02x} at column '
                             f'{e.start + 1})') from None
        text = text.strip()
        if not text or text.startswith('#'):
            return None
        if self.fmt is None:
            self.fmt = 'json' if text.startswith('{') else 'csv'
            self.first = True
        if self.fmt == 'json':
            pose = _pose_from_json(text, where)
        else:
            pose = _pose_from_csv(text, where, self.first)
        self.first = False
        return pose


#: Bytes of plain decimal CSV (:func:`_plain_csv`).
_PLAIN = b'0123456789.eE+-,\n'
_ONES = 0x0101010101010101


def _tables():
    """Return the constants of :func:`_plain_csv` (numpy imported lazily)."""
    global _TABLES
    if _TABLES is None:
        import numpy as np
        low = np.array([(1 << (8 * c)) - 1 if c < 8 else (1 << 64) - 1
                        for c in range(9)], dtype=np.uint64)
        p10l = [np.longdouble(1)]
        for _ in range(27):
            p10l.append(p10l[-1] * 10)       # exact: 5^27 < 2^64
        _TABLES = (low, np.array(p10l, dtype=np.longdouble),
                   np.array([10.0 ** k for k in range(23)]),
                   np.finfo(np.longdouble).nmant == 63
                   and np.dtype(np.longdouble).itemsize == 16,
                   np.uint64(0x30 * _ONES))
    return _TABLES


_TABLES = None


def _digits8(w):
    """Return the values of 8 ASCII digits per uint64 (first: low byte)."""
    import numpy as np
    u = np.uint64
    v = w - _tables()[4]
    v = (v * u(10) + (v >> u(8))) & u(0x00FF00FF00FF00FF)
    v = (v * u(100) + (v >> u(16))) & u(0x0000FFFF0000FFFF)
    return (v * u(10000) + (v >> u(32))) & u(0xFFFFFFFF)


def _masked(w, low):
    """Return ``w`` with its ``low`` lowest bytes replaced by ASCII '0'."""
    table, _, _, _, zeros = _tables()
    m = table[low]
    return (w & ~m) | (zeros & m)


def _plain_csv(block, count, check=True):
    """Parse ``count`` lines of 7 plain decimal numbers, or return None.

    Each field ``[+-]digits[.digits][(e|E)[+-]digits]`` (at most 4
    exponent digits), commas between, a newline after each line;
    anything else returns None (:func:`_fast_csv` then asks
    ``numpy.loadtxt``).  The values are Python's ``float`` of each field,
    bit for bit: the mantissa's digits (points removed) are read 8 at a
    time from uint64 words; where the mantissa is below 2^53 and the
    power of ten at most 22 (both exact) one IEEE operation rounds once
    (Clinger's fast path); else the x87 64-bit product or quotient of the
    exact mantissa (at most 19 significant digits) and the exact power of
    ten (at most 27), rounded to 53 bits, is the correctly rounded value
    unless it lies on a midpoint of two doubles; such fields, and longer
    or larger ones, are ``float`` itself.  Only on x87 ``long double``
    (else None).  ``check=False``: the caller has checked the bytes.
    """
    import numpy as np
    _, p10l, p10, x87, _ = _tables()
    u64 = np.uint64
    if not x87 or (check and block.translate(None, _PLAIN)):
        return None
    buf = np.frombuffer(block, dtype=np.uint8)
    # every byte that is not a digit: separators, points, signs, exponents
    at = np.flatnonzero((buf < 48) | (buf > 57))
    c = buf[at]
    sep = (c == 44) | (c == 10)
    nf = 7 * count
    pos = at[sep]
    if len(pos) != nf:
        return None
    kinds = c[sep].reshape(count, 7)
    if not ((kinds[:, :6] == 44).all() and (kinds[:, 6] == 10).all()):
        return None
    field = np.cumsum(sep) - sep        # the field of each special byte
    start = np.empty(nf, dtype=np.int64)
    start[0] = 0
    start[1:] = pos[:-1] + 1
    end = pos
    other = ~sep
    at, c, field = at[other], c[other], field[other]
    is_e = c > 57
    fe = field[is_e]
    if np.any(np.diff(fe) == 0):
        return None                     # two exponents in a field
    e_at = end.copy()
    e_at[fe] = at[is_e]
    has_e = np.zeros(nf, dtype=bool)
    has_e[fe] = True
    is_dot = c == 46
    fd = field[is_dot]
    dp = at[is_dot]
    if np.any(np.diff(fd) == 0) or np.any(dp > e_at[fd]):
        return None                     # two points, or one in the exponent
    has_dot = np.zeros(nf, dtype=bool)
    has_dot[fd] = True
    dot_at = np.zeros(nf, dtype=np.int64)
    dot_at[fd] = dp
    is_sign = ~is_e & ~is_dot
    fs = field[is_sign]
    sp = at[is_sign]
    lead = sp == start[fs]
    after = has_e[fs] & (sp == e_at[fs] + 1)
    if not np.all(lead | after):
        return None                     # a sign elsewhere
    minus = c[is_sign] == 45
    s0 = np.zeros(nf, dtype=np.int64)
    s0[fs[lead]] = 1
    neg = np.zeros(nf, dtype=bool)
    neg[fs[lead]] = minus[lead]
    es = np.zeros(nf, dtype=np.int64)
    es[fs[after]] = 1
    eneg = np.zeros(nf, dtype=bool)
    eneg[fs[after]] = minus[after]
    nd = e_at - start - s0 - has_dot
    if np.any(nd < 1):
        return None
    # the same block without points: each mantissa's digits contiguous
    dots_before = np.cumsum(has_dot) - has_dot
    packed = b''.join([b'0' * 24, block.replace(b'.', b''), b'0' * 8])
    u = np.ndarray((len(packed) - 7,), dtype='<u8', buffer=packed,
                   strides=(1,))                # the uint64 at every byte
    shift = 24 - dots_before - has_dot
    me = e_at + shift                           # mantissa end, in packed
    skip = np.maximum(24 - nd, 0)               # window bytes before it
    mant = _digits8(_masked(u[me - 8], np.clip(skip - 16, 0, 8)))
    long = np.flatnonzero(nd > 8)
    if long.size:
        mid = _digits8(_masked(u[me[long] - 16],
                               np.clip(skip[long] - 8, 0, 8)))
        mant[long] += mid * u64(10 ** 8)
        longer = long[nd[long] > 16]
        if longer.size:
            top = _digits8(_masked(u[me[longer] - 24], skip[longer]))
            mant[longer] += top * u64(10 ** 16)
            bad = longer[(nd[longer] > 24) | (top >= u64(1000))]
        else:
            bad = longer
    else:
        bad = long
    frac = np.where(has_dot, e_at - dot_at - 1, 0)
    e10 = -frac
    fe = np.flatnonzero(has_e)
    if fe.size:
        nexp = end[fe] - e_at[fe] - 1 - es[fe]
        if np.any(nexp < 1) or np.any(nexp > 4):
            return None
        ex = _digits8(_masked(u[end[fe] + shift[fe] - 8],
                              8 - nexp)).astype(np.int64)
        e10[fe] += np.where(eneg[fe], -ex, ex)
    # Clinger's fast path: an exact integer and an exact power of ten,
    # one rounding (mantissas below 2^53, |exponent| <= 22)
    v = np.empty(nf)
    easy = (mant < u64(1 << 53)) & (np.abs(e10) <= 22)
    ez = np.flatnonzero(easy)
    m = mant[ez].astype(np.float64)
    k = e10[ez]
    p = p10[np.abs(k)]
    v[ez] = np.where(k >= 0, m * p, m / p)
    # else: the x87 64-bit quotient, rounded to 53 bits unless it lies on
    # a midpoint (then the two roundings may differ: float() decides)
    hard = np.flatnonzero(~easy)
    slow = bad
    if hard.size:
        k = e10[hard]
        ok = np.abs(k) <= 27
        ml = mant[hard].astype(np.longdouble)
        pl = p10l[np.minimum(np.abs(k), 27)]
        with np.errstate(all='ignore'):
            r = np.where(k >= 0, ml * pl, ml / pl)
        w = r.astype(np.float64)
        sig = r.view(np.uint64)[::2]
        ok &= (sig & u64(0x7FF)) != u64(0x400)
        ok &= np.abs(w) >= 2.2250738585072014e-308
        v[hard] = w
        slow = np.union1d(slow, hard[~ok])
    v = np.where(neg, -v, v)
    for i in slow.tolist():
        v[i] = float(block[start[i]:end[i]])
    return v.reshape(count, 7)


def _fast_csv(block, count):
    """Parse ``count`` complete lines of plain numeric CSV, or None."""
    import io

    import numpy as np
    if b'\r' in block:
        block = block.replace(b'\r\n', b'\n')
        if b'\r' in block:
            return None
    if not block.translate(None, _PLAIN):
        values = _plain_csv(block, count, check=False)
        if values is not None:
            return values
    elif block.translate(None, _NUMERIC):
        return None
    try:
        values = np.loadtxt(io.BytesIO(block), delimiter=',', comments=None,
                            dtype=float, ndmin=2, quotechar=None)
    except ValueError:
        return None
    if values.shape != (count, 7):
        return None                      # blank lines, other counts
    return values


def read_chunks(path, size=CHUNK):
    """Yield :class:`PoseChunk` of at most ``size`` poses, in file order.

    The same poses, line numbers and errors as reading line by line
    (:func:`read_poses`): the first block and any block that is not plain
    numeric CSV are read line by line; other blocks of complete lines go
    through ``numpy.loadtxt``, whose accepted numbers are a subset of
    Python's ``float`` (a block it refuses is read line by line, for the
    message).  A bad line raises :class:`InputError` after the poses
    before it have been yielded.
    """
    import numpy as np
    f = _open(path)
    reader = _LineReader(path)
    with f:
        number = 0                       # lines consumed so far
        rest = b''
        lines, values = [], []
        held = 0
        block_size = FIRST_BLOCK
        while True:
            try:
                data = f.read(block_size)
            except OSError as e:
                raise InputError(f'{path}: cannot read: '
                                 f'{e.strerror or e}') from None
            block_size = BLOCK
            block = rest + data
            if data:
                cut = block.rfind(b'\n') + 1
                if not cut and len(block) > POSE_LINE_LIMIT:
                    cut = len(block)     # one long line: refused below
                block, rest = block[:cut], block[cut:]
            else:
                rest = b''
            if block:
                count = block.count(b'\n') + (not block.endswith(b'\n'))
                parsed = None
                if reader.fmt == 'csv' and not reader.first and \
                        number > 0 and count * 8 <= len(block) and \
                        len(block) <= count * POSE_LINE_LIMIT:
                    parsed = _longest_ok(block, count) and \
                        _fast_csv(block, count)
                if parsed is not None and parsed is not False:
                    lines.append(np.arange(number + 1, number + count + 1))
                    values.append(parsed)
                    held += count
                    number += count
                else:
                    poses = []
                    error = None
                    parts = block.split(b'\n')
                    if not parts[-1]:
                        parts.pop()
                    for k, raw in enumerate(parts):
                        number += 1
                        if k < len(parts) - 1 or block.endswith(b'\n'):
                            raw += b'\n'
                        try:
                            pose = reader.pose(raw, number)
                        except InputError as e:
                            error = e
                            break
                        if pose is not None:
                            poses.append((number, *pose[0], *pose[1]))
                    if poses:
                        arr = np.array(poses, dtype=float)
                        lines.append(arr[:, 0].astype(np.int64))
                        values.append(arr[:, 1:])
                        held += len(poses)
                    if error is not None:
                        yield from _flush(lines, values, size)
                        raise error
            while held >= size or (not data and held):
                out, held = _take(lines, values, size)
                yield out
            if not data:
                return


def _longest_ok(block, count):
    """Tell whether no line of ``block`` exceeds :data:`POSE_LINE_LIMIT`."""
    if len(block) <= POSE_LINE_LIMIT:
        return True
    import numpy as np
    ends = np.flatnonzero(np.frombuffer(block, dtype=np.uint8) == 10)
    return bool(np.max(np.diff(ends, prepend=-1)) <= POSE_LINE_LIMIT) and \
        len(block) - 1 - ends[-1] <= POSE_LINE_LIMIT


def _take(lines, values, size):
    """Up to ``size`` poses off the front of the pending lists."""
    import numpy as np
    line = np.concatenate(lines)
    value = np.concatenate(values)
    lines.clear()
    values.clear()
    if len(line) > size:
        lines.append(line[size:])
        values.append(value[size:])
        line, value = line[:size], value[:size]
    return (PoseChunk(line, value[:, :3], value[:, 3:]),
            sum(len(v) for v in values))


def _flush(lines, values, size):
    held = sum(len(v) for v in values)
    while held:
        out, held = _take(lines, values, size)
        yield out


def file_size(path):
    """Size of ``path`` in bytes, or None (for progress bars only)."""
    import os
    try:
        return os.stat(path).st_size
    except (OSError, ValueError):
        return None


def read_poses(path):
    """Yield ``(line number, position, orientation)`` from JSON lines or CSV.

    The format is that of the first line that is neither blank nor a
    ``#`` comment: JSON when it starts with ``{``.  A CSV file may start
    with a header line (no numbers in it).  Lines are at most
    :data:`POSE_LINE_LIMIT` bytes of UTF-8.  Read in chunks
    (:func:`read_chunks`), yielded one pose at a time.
    """
    for chunk in read_chunks(path):
        for n, v in zip(chunk.lines.tolist(),
                        zip(chunk.positions.tolist(),
                            chunk.orientations.tolist())):
            yield n, tuple(v[0]), tuple(v[1])


#: ``--poses`` help shared by the commands that read pose files.
POSES_HELP = (f'JSON lines or CSV of poses, read in chunks (lines at '
              f'most {POSE_LINE_LIMIT:,} bytes)')

#: This module's lines of the ``--help`` limits.
LIMITS = f"""  pose files       UTF-8 JSON lines or CSV, read in chunks; lines at
                   most {POSE_LINE_LIMIT:,} bytes, JSON nested at most \
{JSON_DEPTH_LIMIT} deep;"""
