"""The guard's cheap step certificate: no zero of ``N`` on a short step.

With ``G_k`` bounding ``|dN/dv_k|`` over a box that holds the segment
(:meth:`SingularityPolynomial.box_bounds`, coefficient rounding included),
``|N(s) - N(e)| <= sum_k |v_k(1) - v_k(0)| G_k`` for either end ``e``, so
``|N(e)|`` larger than that sum rules out every crossing and touch.  Far
cheaper than the exact sign test for the small steps of a command stream;
when it fails, the exact test decides (:meth:`Mechanism.check_step`).

The box bounds are cached and reused while the steps stay inside the box
and the box stays tight: each :class:`StepCertificate` has its own cache,
so two guards on one mechanism never share (or fight over) it.
"""

import math

#: The cached box is rebuilt when a step's corner needs more than this
#: factor of it (plus :data:`PAD_REUSE` pads): looser boxes give weaker
#: certificates.
REUSE_FACTOR = 1.2

#: Pads of slack before a cached box counts as too large (see above).
PAD_REUSE = 4.0

#: A new box is this factor larger than the step's corner, plus one pad,
#: so that the next steps nearby reuse it.
GROWTH = 1.05

#: The pad, as a fraction of the characteristic length (positions) and in
#: Rodrigues units (orientations).
PAD = 0.002

#: The certificate's margin over the slope bound: the rounding of the sum
#: of six products (the partials are already upper bounds).
SLOPE_MARGIN = 1.001


class StepCertificate:
    """Prove cheaply that ``N`` has no zero on a short segment.

    Parameters
    ----------
    polynomial : SingularityPolynomial
    characteristic_length : float
        Scale of the position pad (:data:`PAD`).
    """

    def __init__(self, polynomial, characteristic_length):
        self.polynomial = polynomial
        # (+ 0.0: a length of -0.0 pads by 0.0, as abs() made it before)
        self._pad = [PAD * characteristic_length + 0.0] * 3 + [PAD] * 3
        self._box = None            # (outer corner, value, partials)

    def __call__(self, ta, xa, tb, xb, anchor):
        """Tell whether the segment ``(ta, xa) -> (tb, xb)`` is free of ``N = 0``.

        Parameters
        ----------
        ta, xa, tb, xb : sequences of 3 floats
            Ends of the segment (position, Rodrigues parameters); plain
            floats (:attr:`PoseEvaluation.t`, ``.x``) are fastest.
        anchor : float
            A lower bound of ``max(|N(a)|, |N(b)|)`` for the exact ``N``
            (:attr:`PoseEvaluation.polynomial` less its
            ``polynomial_error``).

        Returns
        -------
        bool
            True only when no zero is possible; False says nothing.
        """
        # Six numbers: plain floats are faster here than numpy calls, and
        # written out faster than loops (the same operations in order).
        a0, a1, a2 = ta
        a3, a4, a5 = xa
        b0, b1, b2 = tb
        b3, b4, b5 = xb
        # max(|a_k|, |b_k|) as comparisons, in max's order (it keeps the
        # first unless the second is larger), |v| as v or -v (-0.0 for
        # -0.0, which no comparison and no sum here tells from 0.0)
        u, v = a0 if a0 >= 0.0 else -a0, b0 if b0 >= 0.0 else -b0
        c0 = v if v > u else u
        u, v = a1 if a1 >= 0.0 else -a1, b1 if b1 >= 0.0 else -b1
        c1 = v if v > u else u
        u, v = a2 if a2 >= 0.0 else -a2, b2 if b2 >= 0.0 else -b2
        c2 = v if v > u else u
        u, v = a3 if a3 >= 0.0 else -a3, b3 if b3 >= 0.0 else -b3
        c3 = v if v > u else u
        u, v = a4 if a4 >= 0.0 else -a4, b4 if b4 >= 0.0 else -b4
        c4 = v if v > u else u
        u, v = a5 if a5 >= 0.0 else -a5, b5 if b5 >= 0.0 else -b5
        c5 = v if v > u else u
        box = self._box
        # Reused while it holds the step's corner and is not too loose
        # (positions padded by p, orientations by q).
        if box is not None:
            o0, o1, o2, o3, o4, o5 = box[0]
            p, q = self._pad[0], self._pad[3]
            rf, pr = REUSE_FACTOR, PAD_REUSE
            if c0 > o0 or o0 > rf * c0 + pr * p or \
                    c1 > o1 or o1 > rf * c1 + pr * p or \
                    c2 > o2 or o2 > rf * c2 + pr * p or \
                    c3 > o3 or o3 > rf * c3 + pr * q or \
                    c4 > o4 or o4 > rf * c4 + pr * q or \
                    c5 > o5 or o5 > rf * c5 + pr * q:
                box = None
        if box is None:
            corner = [c0, c1, c2, c3, c4, c5]
            outer = [GROWTH * c + p for c, p in zip(corner, self._pad)]
            value, partials = self.polynomial.box_bounds(outer[:3],
                                                         outer[3:])
            partials = partials.tolist()
            if not all(map(math.isfinite, partials)):
                return False        # never cache a useless box
            box = self._box = (outer, value, partials)
        g0, g1, g2, g3, g4, g5 = box[2]
        d0, d1, d2, d3, d4, d5 = (b0 - a0, b1 - a1, b2 - a2, b3 - a3,
                                  b4 - a4, b5 - a5)
        slope = ((d0 if d0 >= 0.0 else -d0) * g0
                 + (d1 if d1 >= 0.0 else -d1) * g1
                 + (d2 if d2 >= 0.0 else -d2) * g2
                 + (d3 if d3 >= 0.0 else -d3) * g3
                 + (d4 if d4 >= 0.0 else -d4) * g4
                 + (d5 if d5 >= 0.0 else -d5) * g5)
        return anchor > SLOPE_MARGIN * slope
