"""What every ``fpm-guard`` command shares: errors, numbers, JSON, loading."""

import argparse
import contextlib
import csv
import gc
import json
import math

POSE_HELP = 'x y z qx qy qz qw (metres; quaternion in geometry_msgs order)'


class InputError(Exception):
    """Bad user input: printed as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (exit status 2)."""

    def error(self, message):
        """Raise :class:`InputError` instead of exiting."""
        raise InputError(f'{self.prog}: {message} (see {self.prog} --help)')


def number(text):
    """Parse a finite float argument (argparse ``type``)."""
    text = text.strip()          # see protect_negative_numbers
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'expected a number, got {brief(text)}') from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(
            f'expected a finite number, got {brief(text)}')
    return value


def csv_numbers(text, where, header_allowed, expected):
    """Return the numbers of one CSV line, or None for a header or no cells.

    ``expected`` names what the line should hold, for the error
    (``{where}: expected {expected}, got ...``).  A line without quotes
    and line breaks is split at commas (what ``csv.reader`` gives for it;
    a line break inside a line is its error).
    """
    if '"' in text or '\r' in text or '\n' in text:
        try:
            row = next(csv.reader([text]))
        except csv.Error as e:
            raise InputError(f'{where}: invalid CSV: {e}') from None
    else:
        row = text.split(',')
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
            return None                 # a header line
        raise InputError(f'{where}: expected {expected}, got '
                         f'{brief(text, 80)}')
    return values


def brief(text, limit=40):
    """``repr(text)``, cut to ``limit`` characters (for messages)."""
    text = str(text)
    return repr(text) if len(text) <= limit else repr(text[:limit]) + '...'


def protect_negative_numbers(argv):
    """Let values such as ``-1.2e-05`` through argparse as numbers."""
    out = []
    for token in argv:
        if token.startswith('-') and len(token) > 1:
            try:
                float(token)
            except ValueError:
                pass
            else:
                token = ' ' + token
        out.append(token)
    return out


def json_line(obj):
    """One line of strict JSON; non-finite numbers become null."""
    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v
    return json.dumps(clean(obj), allow_nan=False) + '\n'


def pose(values):
    """Split seven numbers into ``(position, orientation)``."""
    return tuple(values[:3]), tuple(values[3:])


def load_mechanism(args):
    """Load ``--geometry`` (or the bundled one); errors are one line."""
    from fpm_guard.core import GeometryError
    from fpm_guard.core import Mechanism
    try:
        return Mechanism.from_file(args.geometry)
    except GeometryError as e:
        raise InputError(str(e)) from None
    except (ValueError, ArithmeticError) as e:
        raise InputError(f'{args.geometry or "the bundled geometry"}: cannot '
                         f'use this geometry ({type(e).__name__}: {e})') \
            from None


def limits_of(mech):
    """Return the mechanism's :class:`Limits`, or None when it has none."""
    limits = getattr(mech, 'limits', None)
    return None if limits is None or limits.empty else limits


def violation_dicts(found):
    """Return :class:`Violation` tuples as JSON-ready dicts."""
    return [{'code': v.code, 'value': float(v.value), 'bound': float(v.bound)}
            for v in found]


def limits_text(found):
    """Describe violations on one line (``none`` when there are none)."""
    return '; '.join(f'{v.code} {v.value:.6g} (bound {v.bound:.6g})'
                     for v in found) or 'none'


def fmt(v):
    """Format a figure for the text output."""
    return f'{v: .6g}'


def evaluate(mech, position, orientation, where, fields=False):
    """Evaluate one pose; bad poses become one line naming ``where``.

    With ``fields``, returns the :meth:`PoseEvaluation.as_dict` fields
    (computed here, so that their errors name the pose too).
    """
    try:
        e = mech.evaluate(position, orientation)
        return e.as_dict() if fields else e
    except (ValueError, ArithmeticError) as e:
        raise InputError(f'{where}: {e}') from None


@contextlib.contextmanager
def no_cycle_collection():
    """Pause Python's cyclic garbage collector (the batch loops).

    The commands build and drop many small lists and dicts per chunk
    (none in reference cycles); the collector's passes over them cost
    as much as building them.  Memory is still freed by reference
    counting; the collector is restored after.
    """
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()
