"""Benchmark of the forward kinematics against a numpy baseline, in one run.

Usage: ``python bench/fk.py [--json] [--repeat N] [--batch N]``.  Each
single-pose figure is the median over ``repeat`` timed blocks (each block
loops enough calls to take about 20 ms) of ``time.perf_counter``, on the
bundled demo hexapod, for a tracking step (the start is the previous pose,
0.1 mm and 0.01 rad away).  The baseline is a naive Newton iteration in
numpy (Jacobian rows with numpy, ``np.linalg.solve`` per step, no branch
check, no certificate) to the same tolerance from the same start.  The
batched figures are poses per second of :func:`forward_batch` on a smooth
recording (chained) and on independent starts 1 mm from the answers,
medians of ``repeat // 2`` runs, with a batched baseline in the same run:
plain vectorized Newton (``np.linalg.solve`` on the stacked (n, 6, 6)
systems per step, no branch check, no proofs) from the same independent
starts.  The load average at the start and ``OPENBLAS_NUM_THREADS`` are
printed too: the figures depend on both.  Like ``fpm-guard``, the
benchmark runs one BLAS thread unless ``OPENBLAS_NUM_THREADS`` is set
(``OPENBLAS_NUM_THREADS=2 python bench/fk.py`` for numpy's default on this
machine).
"""

import os

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')   # before numpy, as the CLI

import argparse  # noqa: E402, I100
import json  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

from core import _per_call  # noqa: E402 - bench/core.py, beside this
from fpm_guard.core import Mechanism  # noqa: E402
from fpm_guard.core.forward import forward  # noqa: E402
from fpm_guard.core.forward import forward_batch  # noqa: E402
import numpy as np  # noqa: E402


def _matrix(q):
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def naive_forward(mech, lengths, t, q, tol, steps=50):
    """Plain Newton with numpy: the baseline (no checks of any kind)."""
    t = np.array(t, dtype=float)
    q = np.array(q, dtype=float)
    for _ in range(steps):
        r = mech.platform_points @ _matrix(q).T
        u = t + r - mech.base_points
        d = np.linalg.norm(u, axis=1)
        e = lengths - d
        if np.max(np.abs(e)) <= tol:
            return t, q
        unit = u / d[:, None]
        s = np.linalg.solve(np.hstack([unit, np.cross(r, unit)]), e)
        t = t + s[:3]
        h = np.concatenate([s[3:] / 2, [1.0]])
        v = h[3] * q[:3] + q[3] * h[:3] + np.cross(h[:3], q[:3])
        q = np.concatenate([v, [h[3] * q[3] - h[:3] @ q[:3]]])
        q /= np.linalg.norm(q)
    return None


def naive_batch(mech, lengths, t, q, tol, steps=50):
    """Plain vectorized Newton with numpy: the batched baseline."""
    t = np.array(t, dtype=float)
    q = np.array(q, dtype=float)
    a = mech.platform_points
    for _ in range(steps):
        x, y, z, w = q.T
        r = np.empty((len(q), 3, 3))
        r[:, 0] = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w),
                            2 * (x * z + y * w)], axis=1)
        r[:, 1] = np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z),
                            2 * (y * z - x * w)], axis=1)
        r[:, 2] = np.stack([2 * (x * z - y * w), 2 * (y * z + x * w),
                            1 - 2 * (x * x + y * y)], axis=1)
        p = (r @ a.T).swapaxes(1, 2)
        u = t[:, None] + p - mech.base_points
        d = np.linalg.norm(u, axis=2)
        e = lengths - d
        if np.max(np.abs(e)) <= tol:
            return t, q
        unit = u / d[:, :, None]
        s = np.linalg.solve(np.concatenate([unit, np.cross(p, unit)], 2),
                            e[:, :, None])[:, :, 0]
        t = t + s[:, :3]
        h = s[:, 3:] / 2
        v = q[:, :3] + q[:, 3:] * h + np.cross(h, q[:, :3])
        q = np.concatenate([v, q[:, 3:] - np.einsum('ni,ni->n', h,
                                                    q[:, :3])[:, None]], 1)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
    return None


def _recording(mech, n):
    s = np.linspace(0.0, 1.0, n)
    t = np.stack([0.03 * np.sin(6 * s), 0.02 * np.cos(4 * s),
                  0.3 + 0.02 * np.sin(3 * s)], axis=1)
    ang = 0.3 * np.sin(5 * s)
    q = np.stack([0.1 * np.sin(ang / 2), 0 * s, np.sin(ang / 2),
                  np.cos(ang / 2)], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return t, q, mech.evaluate_batch(t, q)['leg_lengths']


def run(repeat=7, batch=100_000):
    mech = Mechanism.from_file()
    t1, q1 = [0.01, 0.0, 0.31], [0.0, 0.0, 0.05, 1.0]
    t0, q0 = [0.0101, 0.0, 0.3101], [0.0, 0.005, 0.055, 1.0]
    q0 = list(np.array(q0) / np.linalg.norm(q0))
    lengths = list(mech.evaluate(t1, q1).lengths)
    prev = forward(mech, mech.evaluate(t0, q0).lengths, near=(t0, q0))
    tol = 1e-10 * max(mech.size, mech.characteristic_length)
    res = {'load_average': os.getloadavg()[0],
           'openblas_threads': os.environ.get('OPENBLAS_NUM_THREADS', '')}
    res['naive_numpy_newton_us'] = _per_call(
        lambda: naive_forward(mech, np.array(lengths), t0, q0, tol),
        repeat) * 1e6
    res['forward_near_result_us'] = _per_call(
        lambda: forward(mech, lengths, near=prev), repeat) * 1e6
    res['forward_near_pose_us'] = _per_call(
        lambda: forward(mech, lengths, near=(t0, q0)), repeat) * 1e6
    res['forward_iterations'] = forward(mech, lengths, near=prev).iterations
    t, q, legs = _recording(mech, batch)
    times = []
    for _ in range(max(1, repeat // 2)):
        start = time.perf_counter()
        out = forward_batch(mech, legs, near=(t[0], q[0]))
        times.append(time.perf_counter() - start)
    res['batch_recording_poses_per_s'] = batch / statistics.median(times)
    res['batch_recording_converged'] = float(np.mean(out.converged))
    rng = np.random.default_rng(0)
    starts = t + rng.normal(scale=1e-3 / np.sqrt(3), size=t.shape)
    times = []
    for _ in range(max(1, repeat // 2)):
        start = time.perf_counter()
        out = forward_batch(mech, legs, near=(starts, q))
        times.append(time.perf_counter() - start)
    res['batch_independent_poses_per_s'] = batch / statistics.median(times)
    res['batch_independent_converged'] = float(np.mean(out.converged))
    times = []
    for _ in range(max(1, repeat // 2)):
        start = time.perf_counter()
        naive_batch(mech, legs, starts, q, tol)
        times.append(time.perf_counter() - start)
    res['naive_batch_poses_per_s'] = batch / statistics.median(times)
    res['batch'] = batch
    return res


def main():
    """Run the benchmark and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--json', action='store_true')
    parser.add_argument('--repeat', type=int, default=7)
    parser.add_argument('--batch', type=int, default=100_000)
    args = parser.parse_args()
    res = run(args.repeat, args.batch)
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f'{k:<34}{v:,.3f}' if isinstance(v, float)
                  else f'{k:<34}{v}')


if __name__ == '__main__':
    main()
