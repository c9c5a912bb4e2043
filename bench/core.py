"""Benchmark of the core against a numpy baseline, in one run.

Usage: ``python bench/core.py [--json] [--repeat N]``.  Each figure is the
median over ``repeat`` timed blocks (each block loops enough calls to take
about 20 ms), measured with ``time.perf_counter`` on the bundled demo
hexapod.  The baseline is ``np.linalg.det`` of a prebuilt 6x6 (single) and
of a prebuilt ``(n, 6, 6)`` stack (batched).
"""

import argparse
import json
import statistics
import time

from fpm_guard.core import Mechanism
from fpm_guard.core.certificate import StepCertificate
from fpm_guard.core.polynomial import build_coefficients
import numpy as np


def _per_call(fn, repeat, target=0.02):
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        dt = time.perf_counter() - t0
        if dt > target / 4:
            break
        n *= 4
    n = max(1, int(n * target / max(dt, 1e-9)))
    blocks = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        blocks.append((time.perf_counter() - t0) / n)
    return statistics.median(blocks)


def run(repeat=7, batch=100_000):
    mech = Mechanism.from_file()
    rng = np.random.default_rng(0)
    j = mech.jacobian([0.01, 0.0, 0.3], [0.0, 0.0, 0.1, 1.0])
    js = np.repeat(j[None], batch, axis=0) + rng.normal(
        scale=1e-3, size=(batch, 6, 6))
    pos = mech.home_position + rng.uniform(-0.05, 0.05, (batch, 3))
    half = rng.uniform(-0.3, 0.3, (batch, 3)) / 2
    quat = np.concatenate([np.sin(half), np.ones((batch, 1))], axis=1)
    t1, q1 = pos[0], quat[0]
    t2, q2 = pos[1], quat[1]
    res = {}
    res['numpy_det_single_us'] = _per_call(lambda: np.linalg.det(j),
                                           repeat) * 1e6

    def full():
        e = mech.evaluate(t1, q1)
        return e.gradient, e.distance       # the lazy fields, forced

    res['evaluate_single_us'] = _per_call(full, repeat) * 1e6
    res['evaluate_value_only_us'] = _per_call(
        lambda: mech.evaluate(t1, q1), repeat) * 1e6
    res['ratio_single'] = res['evaluate_single_us'] / res[
        'numpy_det_single_us']
    det_batch = _per_call(lambda: np.linalg.det(js), repeat, 0.2)
    res['numpy_det_batch_per_s'] = batch / det_batch
    ev_batch = _per_call(lambda: mech.evaluate_batch(pos, quat), repeat, 0.2)
    res['evaluate_batch_per_s'] = batch / ev_batch
    res['ratio_batch'] = res['numpy_det_batch_per_s'] / res[
        'evaluate_batch_per_s']
    res['polynomial_build_ms'] = _per_call(
        lambda: build_coefficients(mech.base_points, mech.platform_points),
        repeat, 0.1) * 1e3
    res['segment_us'] = _per_call(lambda: mech.segment((t1, q1), (t2, q2)),
                                  repeat) * 1e6
    ta, xa = np.asarray(t1), mech.rodrigues(q1)
    tb, xb = np.asarray(t2), mech.rodrigues(q2)
    res['segment_check_us'] = _per_call(
        lambda: mech.crossings(ta, xa, tb, xb), repeat) * 1e6
    # The guard's usual step: 0.1 mm and 1e-4 in x, proved crossing-free by
    # the Bernstein-free box certificate (falls back to crossings()).
    # Plain floats, as the guard passes them (PoseEvaluation.t and .x).
    tc, xc = ta + 1e-4, xa + 1e-4
    anchor = max(abs(mech.polynomial(ta, xa)), abs(mech.polynomial(tc, xc)))
    ends = [tuple(v.tolist()) for v in (ta, xa, tc, xc)]
    certificate = StepCertificate(mech.polynomial, mech.characteristic_length)
    res['step_certificate_us'] = _per_call(
        lambda: certificate(*ends, anchor), repeat) * 1e6
    res['guard_stream_us'] = _guard_stream(mech, rng, repeat)
    res['batch_size'] = batch
    res['repeat'] = repeat
    return res


def _guard_stream(mech, rng, repeat, n=2000):
    """Microseconds per command of the guard on a smooth stream.

    Steps of about 0.03 mm and 0.003 deg about the home pose, the node's
    usual load: the evaluation, the step certificate and the verdict.
    ``Guard.step`` where there is one (else ``assess`` and ``commit``, so
    this file also runs against older trees for a before/after figure).
    """
    from fpm_guard.core.guard import Guard
    pos = (np.cumsum(rng.normal(scale=3e-5, size=(n, 3)), axis=0)
           + mech.home_position)
    ang = np.cumsum(rng.normal(scale=6e-5, size=(n, 3)), axis=0)
    half = np.linalg.norm(ang, axis=1, keepdims=True) / 2
    quat = np.concatenate([ang / 2, np.cos(half)], axis=1)
    poses = list(zip(map(tuple, pos.tolist()), map(tuple, quat.tolist())))

    def stream():
        guard = Guard(mech)
        step = getattr(guard, 'step', None)
        for p, q in poses:
            if step is not None:
                step(p, q)
            else:
                v = guard.assess(p, q)
                if v.accepted:
                    guard.commit(v)
    return _per_call(stream, repeat, 0.2) / n * 1e6


TARGETS = {
    'evaluate_single_us': ('<=', 10.0),
    'ratio_single': ('<=', 4.0),
    'evaluate_batch_per_s': ('>=', 1e6),
    'polynomial_build_ms': ('<=', 50.0),
    'segment_check_us': ('<=', 50.0),
}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--json', action='store_true')
    parser.add_argument('--repeat', type=int, default=7)
    parser.add_argument('--batch', type=int, default=100_000)
    args = parser.parse_args()
    res = run(args.repeat, args.batch)
    if args.json:
        print(json.dumps(res))
        return
    print(f'{"figure":<26}{"median":>14}  target')
    for key, value in res.items():
        target = TARGETS.get(key)
        mark = ''
        if target:
            op, limit = target
            ok = value <= limit if op == '<=' else value >= limit
            mark = f'{op} {limit:g}  {"met" if ok else "MISSED"}'
        print(f'{key:<26}{value:>14.4g}  {mark}')


if __name__ == '__main__':
    main()
