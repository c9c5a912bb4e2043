"""Bench: certified regions (issue 11) against dense sampling.

Run ``.venv/bin/python bench/certify.py [--repeat N]``.  Every figure is the
median of ``N`` runs (default 7) in this process, after one warm-up run;
the sampling baseline runs in the same process, interleaved.

Measured:

* ``certify`` of the demo hexapod's +-30 mm, +-10 deg region around home
  (refine 0 and the default refinement), and of the three bundled
  geometries' regions that need subdivision (time against boxes);
* ``workspace`` at 5, 10 and 20 deg;
* dense sampling of the +-30 mm, +-10 deg region with
  ``Mechanism.evaluate_batch`` (grids of 3^6 .. 9^6 poses), which proves
  nothing.
"""

import argparse
from pathlib import Path
import statistics
import time

from fpm_guard.core import Mechanism
from fpm_guard.core.certify import certify
from fpm_guard.core.certify import workspace
from fpm_guard.core.rotations import quaternion_multiply
import numpy as np

ROOT = Path(__file__).resolve().parents[1]

GEOMETRY = ROOT / 'config' / 'geometry'
FILES = {'demo': GEOMETRY / 'demo_hexapod.yaml',
         '6-4': GEOMETRY / 'hexapod_6_4.yaml',
         'irregular': ROOT / 'test' / 'data' / 'irregular_hexapod.yaml'}

#: Regions (geometry, centre, half-widths, deg) whose first expansion is
#: undecided (test_certify.py's fixtures and a larger one).
SUBDIVIDED = [
    ('irregular', [0.049, 0.053, 0.498], [0.096, 0.39, 0.146], 19.9),
    ('demo', [0.117, 0.001, 0.268], [0.276, 0.115, 0.075], 18.5),
    ('demo', [0.161, 0.056, 0.388], [0.082, 0.167, 0.29], 12.2),
]


def median_time(fn, repeat):
    fn()
    times = []
    out = None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def grid_poses(mech, lo, hi, deg, per_axis):
    r = np.tan(np.radians(deg) / 2)
    axes = [np.linspace(a, b, per_axis) for a, b in
            zip(list(lo) + [-r] * 3, list(hi) + [r] * 3)]
    v = np.stack(np.meshgrid(*axes, indexing='ij'), -1).reshape(-1, 6)
    rel = np.concatenate([v[:, 3:], np.ones((len(v), 1))], axis=1)
    rel /= np.linalg.norm(rel, axis=1)[:, None]
    return v[:, :3], quaternion_multiply(mech.home_orientation, rel)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=7)
    args = parser.parse_args()
    n = args.repeat
    mechs = {k: Mechanism.from_file(v) for k, v in FILES.items()}
    demo = mechs['demo']
    home = demo.home_position
    lo, hi = home - 0.03, home + 0.03
    print(f'median of {n} runs, seconds\n')
    print('demo +-30 mm, +-10 deg around home')
    for refine in (0, 200):
        s, r = median_time(lambda: certify(demo, lo, hi, 10.0,
                                           refine=refine), n)
        print(f'  certify refine={refine:<4d} {s * 1e3:9.2f} ms  '
              f'{r.result}, sign {r.sign:+d}, boxes {r.boxes}, bound '
              f'{r.min_abs_det_normalized_bound:.4g}, sampled min '
              f'{r.min_abs_det_normalized_sampled:.4g}')
    for per_axis in (3, 5, 7, 9):
        t, q = grid_poses(demo, lo, hi, 10.0, per_axis)
        s, out = median_time(lambda: demo.evaluate_batch(t, q), n)
        det = out['det_normalized']
        print(f'  sampling {per_axis}^6 = {len(t):7d} poses {s * 1e3:9.2f} ms'
              f'  min |det J_n| {np.min(np.abs(det)):.4g}, one sign: '
              f'{bool(np.all(det < 0) or np.all(det > 0))} (no proof)')
    print('\ntime against boxes (refine 0)')
    for key, centre, half, deg in SUBDIVIDED:
        m = mechs[key]
        c, h = np.array(centre), np.array(half)
        s, r = median_time(lambda: certify(m, c - h, c + h, deg, refine=0),
                           n)
        print(f'  {key:9s} {deg:5.1f} deg  {r.result:10s} boxes '
              f'{r.boxes:4d} depth {r.depth:3d}  {s * 1e3:8.2f} ms  '
              f'{s / r.boxes * 1e6:7.1f} us/box')
    m = mechs['demo']
    for budget in (10, 50, 200, 800):
        s, r = median_time(lambda: certify(m, lo, hi, 10.0, refine=budget),
                           n)
        print(f'  demo refine {budget:4d}: boxes {r.boxes:4d}  '
              f'{s * 1e3:8.2f} ms  bound '
              f'{r.min_abs_det_normalized_bound:.4g}')
    print('\nworkspace (tolerance 1e-3)')
    for key in ('demo', '6-4', 'irregular'):
        for deg in (5.0, 10.0, 20.0):
            m = mechs[key]
            s, w = median_time(lambda: workspace(m, deg), max(1, n // 3))
            print(f'  {key:9s} {deg:4.0f} deg: half-width '
                  f'{w.half_width * 1e3:7.2f} mm (not at '
                  f'{w.limit_half_width * 1e3:7.2f} mm, '
                  f'{w.limit.result}), {w.steps} calls, {s * 1e3:8.1f} ms')


if __name__ == '__main__':
    main()
