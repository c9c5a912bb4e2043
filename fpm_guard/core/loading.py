"""Geometry files: finding the bundled ones, YAML, units and validation.

Everything a geometry file can get wrong is caught here, with a message
naming the field; :class:`fpm_guard.core.mechanism.Mechanism` checks the
geometry's invariants (coincident legs, architecture singularities).
"""

import errno
import math
import os
from pathlib import Path
import stat
import sys

import numpy as np

_UNITS = {'m': 1.0, 'cm': 0.01, 'mm': 0.001}

#: Largest ``|coordinate|`` of a joint centre or of the home position,
#: metres (after ``units``).  The degree-9 polynomial's coefficients grow
#: as the ninth power of the coordinates: far beyond this bound they, and
#: the bounds of :meth:`Mechanism.step_certified`, overflow.
COORDINATE_LIMIT = 1e6

#: Smallest size of a geometry file's mechanism (the larger radius of its
#: base and platform joint centres), metres: a micrometre.
SIZE_LIMIT = 1e-6

#: ``characteristic_length`` in a geometry file lies within these factors
#: of the mechanism's size.
LENGTH_FACTORS = (1e-6, 1e6)

#: Largest geometry file read, bytes (a geometry file is under 2 kB).
GEOMETRY_FILE_LIMIT = 1_000_000

#: Longest ``name`` in a geometry file, characters.
NAME_LIMIT = 200

#: Deepest nesting of a geometry file's YAML (a geometry file nests 3).
YAML_DEPTH_LIMIT = 32

DEMO_GEOMETRY = 'demo_hexapod.yaml'


class GeometryError(ValueError):
    """An invalid mechanism geometry; the message names the field."""


def _ament_share(package='fpm_guard'):
    """Return the share folder of ``package`` in the ament index, or None.

    What ``ament_index_python.get_package_share_directory`` returns,
    without importing it (no ROS in the core): ``share/<package>`` of the
    first prefix of ``AMENT_PREFIX_PATH`` whose ``share/ament_index/
    resource_index/packages/<package>`` marker exists.
    """
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix and (Path(prefix) / 'share' / 'ament_index'
                       / 'resource_index' / 'packages' / package).is_file():
            return Path(prefix) / 'share' / package
    return None


def geometry_dir():
    """Return the folder holding the bundled geometry files.

    The source tree's (an editable install), the Python prefix's
    ``share/fpm_guard`` (a pip install), then the ament index's (a colcon
    workspace or a ROS install, through ``AMENT_PREFIX_PATH``).
    """
    here = Path(__file__).resolve().parents[2] / 'config' / 'geometry'
    candidates = [here,
                  Path(sys.prefix) / 'share' / 'fpm_guard' / 'config'
                  / 'geometry']
    share = _ament_share()
    if share is not None:
        candidates.append(share / 'config' / 'geometry')
    for c in candidates:
        if (c / DEMO_GEOMETRY).is_file():
            return c
    raise GeometryError('cannot find the bundled geometry files (looked in '
                        + ', '.join(str(c) for c in candidates) + ')')


def default_geometry_path():
    """Path of the bundled demo hexapod."""
    return geometry_dir() / DEMO_GEOMETRY


#: Types of a number in a parsed geometry (YAML, numpy arrays).
_REAL = (int, float, np.integer, np.floating)


def _brief(value, limit=40):
    """Describe ``value`` briefly for a message, never expanding it.

    Containers are described by their length (a structure of YAML aliases
    would be huge as text), strings cut to ``limit`` characters.
    """
    if isinstance(value, (list, tuple, dict, set)):
        return f'a {type(value).__name__} of {len(value)} items'
    if isinstance(value, int) and not isinstance(value, bool) and \
            value.bit_length() > 64:
        return f'an integer of about {round(value.bit_length() * 0.30103)} ' \
            'digits'
    if isinstance(value, (str, bytes)) and len(value) > limit:
        return repr(value[:limit]) + '...'
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + '...'


def _number(value, name):
    """One number of a geometry file as a float.

    Strings are parsed (YAML 1.1 reads ``1e-3`` as a string); booleans,
    dates, lists and mappings are refused, and so are integers too large
    for a float.
    """
    if isinstance(value, bool) or not isinstance(
            value, _REAL + (str,)):
        raise GeometryError(f'{name}: expected a number, got '
                            f'{_brief(value)}')
    try:
        return float(value)
    except ValueError:
        raise GeometryError(f'{name}: expected a number, got '
                            f'{_brief(value)}') from None
    except OverflowError:
        raise GeometryError(f'{name}: number too large, got '
                            f'{_brief(value)}') from None


def _numbers(value, size, name):
    """Return a list of ``size`` numbers of a geometry file as floats.

    Checks the nesting in plain Python before numpy sees it, so that a
    structure built of YAML aliases is refused without being expanded.
    """
    if not isinstance(value, (list, tuple)):
        raise GeometryError(f'{name}: expected a list of {size} numbers, got '
                            f'{_brief(value)}')
    if len(value) != size:
        raise GeometryError(f'Expected `{name}` to have shape ({size},), got '
                            f'({len(value)},).')
    return [_number(v, f'{name}[{i}]') for i, v in enumerate(value)]


def _rows(value, name):
    """Six rows of three numbers (or 18 numbers) in plain Python."""
    if len(value) == 18 and not any(isinstance(v, (list, tuple))
                                    for v in value):
        return [_number(v, f'{name}[{i}]') for i, v in enumerate(value)]
    if len(value) != 6:
        raise GeometryError(f'{name}: expected shape (6, 3) (six rows of '
                            f'[x, y, z]), got {len(value)} rows')
    out = []
    for i, row in enumerate(value):
        if not isinstance(row, (list, tuple)) or len(row) != 3:
            raise GeometryError(f'{name}: expected shape (6, 3) (six rows of '
                                f'[x, y, z]), got row {i + 1} '
                                f'{_brief(row)}')
        out += [_number(v, f'{name}[{i}][{j}]') for j, v in enumerate(row)]
    return out


def _points(value, name, scale=1.0):
    """Six joint centres as an array (6, 3), times ``scale``, checked.

    Lists and tuples (a parsed file) are checked in plain Python first;
    the coordinates must be finite and within :data:`COORDINATE_LIMIT`
    after scaling.
    """
    try:
        if isinstance(value, (list, tuple)):
            value = _rows(value, name)
        arr = np.asarray(value, dtype=float)
    except GeometryError:
        raise
    except (TypeError, ValueError):
        raise GeometryError(f'{name}: expected 6 rows of 3 numbers') from None
    except OverflowError:
        raise GeometryError(f'{name}: number too large for a float') from None
    if arr.shape == (18,):
        arr = arr.reshape(6, 3)
    if arr.shape != (6, 3):
        raise GeometryError(f'{name}: expected shape (6, 3) (six rows of '
                            f'[x, y, z]), got {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f'{name}: expected finite numbers, got NaN or '
                            'infinity')
    arr = arr * scale
    largest = float(np.max(np.abs(arr)))
    if largest > COORDINATE_LIMIT:
        raise GeometryError(f'{name}: expected |coordinate| <= '
                            f'{COORDINATE_LIMIT:g} m, got {largest:g} m')
    return arr


class _TooDeep(Exception):
    """The YAML being composed nests deeper than :data:`YAML_DEPTH_LIMIT`."""


def _safe_load_shallow(text, limit):
    """``yaml.safe_load(text)``, refusing nesting deeper than ``limit``.

    One pass: the composer counts the collections it is inside and stops
    at the first one too deep (raising :class:`_TooDeep`), before it or
    the constructor recurses further; the same parser events in the same
    order as ``safe_load``.  The scanner stops too at a flow collection
    (``[`` or ``{``) more than ``limit`` deep: before its first token it
    reads ahead through a run of them, each a possible key, in time
    quadratic in the run (0.2 s for a run of a thousand and more, where
    this refuses the file in a millisecond).
    """
    import yaml

    class Loader(yaml.SafeLoader):
        depth = 0

        def fetch_flow_collection_start(self, token_class):
            if self.flow_level >= limit:
                raise _TooDeep
            super().fetch_flow_collection_start(token_class)

        def compose_node(self, parent, index):
            if not self.check_event(yaml.CollectionStartEvent):
                return super().compose_node(parent, index)
            self.depth += 1
            if self.depth > limit:
                raise _TooDeep
            try:
                return super().compose_node(parent, index)
            finally:
                self.depth -= 1

    loader = Loader(text)
    try:
        return loader.get_single_data()
    finally:
        loader.dispose()


def _radius(points):
    """Largest distance of a point from the points' centroid."""
    return float(np.max(np.linalg.norm(points - points.mean(0), axis=1)))


def _name(value):
    """Check the ``name`` of a geometry file: printable, not too long."""
    if value is None:
        return 'mechanism'
    if isinstance(value, bool) or not isinstance(value, (str,) + _REAL):
        raise GeometryError(f'name: expected a string, got {_brief(value)}')
    text = str(value)
    if len(text) > NAME_LIMIT or not text.isprintable():
        raise GeometryError(f'name: expected printable text of at most '
                            f'{NAME_LIMIT} characters, got {_brief(text)}')
    return text


def _vector(value, size, name):
    try:
        arr = np.array(value, dtype=float)      # a copy: the caller's own
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f'{name}: expected {size} numbers') from None
    if arr.shape != (size,):
        raise ValueError(f'Expected `{name}` to have shape ({size},), got '
                         f'{arr.shape}.')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name}: expected finite numbers, got NaN or '
                         'infinity')
    return arr


def _read_regular_file(path, limit):
    """Read at most ``limit`` bytes of a regular file.

    Opened without blocking and checked before reading, so that a FIFO or
    a device given as a geometry file is refused instead of waiting for a
    writer forever.
    """
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        mode = os.fstat(fd).st_mode
        if stat.S_ISDIR(mode):
            raise OSError(errno.EISDIR, 'Is a directory')
        if not stat.S_ISREG(mode):
            raise OSError(errno.EINVAL, 'not a regular file (a FIFO, a '
                          'socket or a device)')
        os.set_blocking(fd, True)
        with os.fdopen(fd, 'rb') as f:
            fd = None
            return f.read(limit)
    finally:
        if fd is not None:
            os.close(fd)


def _scaled(value, scale):
    """``characteristic_length`` in metres: a positive finite number."""
    length = _number(value, 'characteristic_length') * scale
    if not 0.0 < length < math.inf:
        raise GeometryError('characteristic_length: expected a positive '
                            f'number, got {_brief(value)}')
    return length


def mechanism_from_dict(cls, data, source='geometry'):
    """Build a ``cls`` from a parsed geometry mapping (:meth:`Mechanism.from_dict`).

    Every value is checked before the mechanism is built: numbers (not
    booleans; strings that parse as numbers), coordinates within
    :data:`COORDINATE_LIMIT` metres after ``units``, a mechanism of at
    least :data:`SIZE_LIMIT` metres, and a ``characteristic_length``
    within :data:`LENGTH_FACTORS` of its size.
    """
    if not isinstance(data, dict):
        raise GeometryError(f'{source}: expected a mapping with '
                            'base_points and platform_points')
    known = {'name', 'base_points', 'platform_points', 'home',
             'characteristic_length', 'units', 'limits'}
    unknown = [k for k in data if k not in known]
    if unknown:
        raise GeometryError(f'{source}: unknown key {_brief(unknown[0])} '
                            f'(expected {", ".join(sorted(known))})')
    for key in ('base_points', 'platform_points'):
        if key not in data:
            raise GeometryError(f'{source}: missing {key}')
    units = data.get('units', 'm')
    if not isinstance(units, str) or units not in _UNITS:
        raise GeometryError(f'{source}: units: expected one of '
                            f'{", ".join(_UNITS)}, got {_brief(units)}')
    scale = _UNITS[units]
    home = data.get('home')
    home = {} if home is None else home
    if not isinstance(home, dict):
        raise GeometryError(f'{source}: home: expected a mapping with '
                            'position and orientation')
    extra = [k for k in home if k not in ('position', 'orientation')]
    if extra:
        raise GeometryError(f'{source}: home: unknown key '
                            f'{_brief(extra[0])} (expected orientation, '
                            'position)')
    try:
        base = _points(data['base_points'], 'base_points', scale)
        platform = _points(data['platform_points'], 'platform_points',
                           scale)
        size = max(_radius(base), _radius(platform))
        if not size >= SIZE_LIMIT:
            raise GeometryError(
                f'base_points, platform_points: the joint centres lie '
                f'within {size:g} m of their centroids, less than '
                f'{SIZE_LIMIT:g} m')
        position = home.get('position')
        if position is not None:
            position = np.array(_numbers(position, 3, 'home.position'))
            position = _vector(position * scale, 3, 'home.position')
            largest = float(np.max(np.abs(position)))
            if largest > COORDINATE_LIMIT:
                raise GeometryError(
                    f'home.position: expected |coordinate| <= '
                    f'{COORDINATE_LIMIT:g} m, got {largest:g} m')
        orientation = home.get('orientation')
        if orientation is not None:
            orientation = _numbers(orientation, 4, 'home.orientation')
        length = data.get('characteristic_length')
        if length is not None:
            length = _scaled(length, scale)
            low, high = LENGTH_FACTORS
            if not low * size <= length <= high * size:
                raise GeometryError(
                    f'characteristic_length: expected {low:g} to '
                    f'{high:g} times the size of the mechanism '
                    f'({size:g} m), got {length:g} m')
        mechanism = cls(base, platform, position, orientation, length,
                        _name(data.get('name')))
        if data.get('limits') is not None:
            # Parsed against the built mechanism (its joint centres, home
            # rotation and home position, which must lie inside).
            from fpm_guard.core.limits import Limits
            mechanism.limits = Limits.from_mechanism(data['limits'],
                                                     mechanism, scale)
        return mechanism
    except ValueError as e:          # GeometryError included
        raise GeometryError(f'{source}: {e}') from None
    except ArithmeticError as e:
        raise GeometryError(f'{source}: cannot build this mechanism '
                            f'({type(e).__name__}: {e})') from None


def read_geometry(path=None):
    """Read and parse a YAML geometry file; None reads the bundled demo hexapod.

    Keys: ``name``, ``base_points`` (6 rows), ``platform_points`` (6
    rows), optional ``home`` (``position``, ``orientation``),
    ``characteristic_length`` and ``units`` (``m``, ``cm`` or ``mm``;
    converted to metres).  The file is UTF-8 text of at most
    :data:`GEOMETRY_FILE_LIMIT` bytes; :func:`mechanism_from_dict` checks
    the values.

    Returns
    -------
    (object, str)
        The parsed YAML and the path, for messages.
    """
    import yaml            # here: the per-pose path never needs it
    path = Path(default_geometry_path() if path is None else path)
    try:
        raw = _read_regular_file(path, GEOMETRY_FILE_LIMIT + 1)
    except OSError as e:
        raise GeometryError(f'{path}: cannot read: '
                            f'{e.strerror or e}') from None
    except ValueError as e:          # e.g. a NUL in the name
        raise GeometryError(f'{str(path)!r}: cannot read: {e}') from None
    if len(raw) > GEOMETRY_FILE_LIMIT:
        raise GeometryError(f'{path}: larger than {GEOMETRY_FILE_LIMIT} '
                            'bytes: not a geometry file')
    try:
        text = raw.decode('utf-8-sig')
    except UnicodeDecodeError as e:
        line = raw.count(b'\n', 0, e.start) + 1
        raise GeometryError(f'{path}:{line}: not UTF-8 text (byte '
                            f'0x{raw[e.start]:02x})') from None
    try:
        data = _safe_load_shallow(text, YAML_DEPTH_LIMIT)
    except _TooDeep:
        raise GeometryError(f'{path}: invalid YAML: nested deeper than '
                            f'{YAML_DEPTH_LIMIT} levels (a geometry file '
                            'nests 3)') from None
    except yaml.YAMLError as e:
        mark = getattr(e, 'problem_mark', None)
        where = f':{mark.line + 1}' if mark is not None else ''
        problem = getattr(e, 'problem', None) or (
            str(e).splitlines() or [type(e).__name__])[0]
        raise GeometryError(f'{path}{where}: invalid YAML: '
                            f'{problem}') from None
    except RecursionError:
        raise GeometryError(f'{path}: invalid YAML: nested too deeply '
                            '(a geometry file nests 3 levels)') from None
    except ValueError as e:          # an integer of over 4300 digits
        raise GeometryError(f'{path}: invalid YAML: {e}') from None
    return data, str(path)
