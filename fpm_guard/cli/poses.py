"""Pose files: JSON lines or CSV, read line by line, bad lines as file:line."""

import csv
import json

from fpm_guard.cli import common
from fpm_guard.cli.common import InputError

#: Longest line of a pose file, bytes (newline included); files are read
#: line by line, so ``check`` holds one pose at a time.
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
    try:
        row = next(csv.reader([text]))
    except csv.Error as e:
        raise InputError(f'{where}: invalid CSV: {e}') from None
    cells = [c.strip() for c in row]
    if not any(cells):
        return None
    values = []
    for c in cells:
        try:
            values.append(float(c))
        except ValueError:
            values.append(None)
    if None in values:
        if header_allowed and all(v is None for v in values):
            return None                  # a header line
        raise InputError(f'{where}: expected 7 numbers (x,y,z,qx,qy,qz,qw), '
                         f'got {common.brief(text, 80)}')
    if len(values) != 7:
        raise InputError(f'{where}: expected 7 numbers (x,y,z,qx,qy,qz,qw), '
                         f'got {len(values)}')
    return common.pose(values)


def read_poses(path):
    """Yield ``(line number, position, orientation)`` from JSON lines or CSV.

    The format is that of the first line that is neither blank nor a
    ``#`` comment: JSON when it starts with ``{``.  A CSV file may start
    with a header line (no numbers in it).  Read line by line, each at
    most :data:`POSE_LINE_LIMIT` bytes of UTF-8.
    """
    try:
        f = open(path, 'rb')
    except OSError as e:
        raise InputError(f'{path}: cannot read: {e.strerror or e}') from None
    except ValueError as e:              # e.g. a NUL in the name
        raise InputError(f'{common.brief(path)}: cannot read: {e}') from None
    with f:
        fmt = None
        number = 0
        while True:
            try:
                raw = f.readline(POSE_LINE_LIMIT + 1)
            except OSError as e:
                raise InputError(f'{path}: cannot read: '
                                 f'{e.strerror or e}') from None
            if not raw:
                return
            number += 1
            where = f'{path}:{number}'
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
                continue
            if fmt is None:
                fmt = 'json' if text.startswith('{') else 'csv'
                first = True
            if fmt == 'json':
                pose = _pose_from_json(text, where)
            else:
                pose = _pose_from_csv(text, where, first)
            first = False
            if pose is not None:
                yield number, *pose


#: ``--poses`` help shared by the commands that read pose files.
POSES_HELP = (f'JSON lines or CSV of poses, read line by line (lines at '
              f'most {POSE_LINE_LIMIT:,} bytes)')

#: This module's lines of the ``--help`` limits.
LIMITS = f"""  pose files       UTF-8 JSON lines or CSV, read line by line; lines at
                   most {POSE_LINE_LIMIT:,} bytes, JSON nested at most \
{JSON_DEPTH_LIMIT} deep;"""
