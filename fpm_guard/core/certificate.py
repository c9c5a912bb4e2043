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
        self._pad = [PAD * characteristic_length] * 3 + [PAD] * 3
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
        c0, c1, c2 = max(abs(a0), abs(b0)), max(abs(a1), abs(b1)), \
            max(abs(a2), abs(b2))
        c3, c4, c5 = max(abs(a3), abs(b3)), max(abs(a4), abs(b4)), \
            max(abs(a5), abs(b5))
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
        slope = (abs(b0 - a0) * g0 + abs(b1 - a1) * g1 + abs(b2 - a2) * g2
                 + abs(b3 - a3) * g3 + abs(b4 - a4) * g4 + abs(b5 - a5) * g5)
        return anchor > SLOPE_MARGIN * slope
