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
        # Six numbers: plain floats are faster here than numpy calls.
        a = [*ta, *xa]
        b = [*tb, *xb]
        corner = [max(abs(u), abs(v)) for u, v in zip(a, b)]
        box = self._box
        pad = self._pad
        if box is None or any(c > o or o > REUSE_FACTOR * c + PAD_REUSE * p
                              for c, o, p in zip(corner, box[0], pad)):
            outer = [GROWTH * c + p for c, p in zip(corner, pad)]
            value, partials = self.polynomial.box_bounds(outer[:3],
                                                         outer[3:])
            partials = partials.tolist()
            if not all(map(math.isfinite, partials)):
                return False        # never cache a useless box
            box = self._box = (outer, value, partials)
        partials = box[2]
        slope = sum(abs(v - u) * g for u, v, g in zip(a, b, partials))
        return anchor > SLOPE_MARGIN * slope
