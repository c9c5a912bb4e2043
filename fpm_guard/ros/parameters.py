"""The node's parameters, derived from :class:`GuardConfig`.

Every :class:`GuardConfig` field is a parameter of the same name, except
the bands: each metric keeps its own pair, ``<metric>.reject_band`` and
``<metric>.warn_band`` (nested YAML ``det_raw: {reject_band: ...}``), so
that switching ``metric`` alone switches to bands meant for it.  The bands
of ``det_normalized`` default to 0.02 and 0.25 (unit-free); those of
``det_raw`` and ``distance`` to the same fraction of their value at the
geometry's home pose (:func:`fpm_guard.core.guard.default_bands`), so the
home pose gets the same verdict whichever metric is chosen.
"""

from dataclasses import fields

from fpm_guard.core.guard import GuardConfig
from fpm_guard.core.guard import METRICS
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import ParameterNotDeclaredException
from rclpy.parameter import Parameter
from rclpy.parameter_service import ParameterService

#: The band fields of :class:`GuardConfig`, kept per metric.
BANDS = ('reject_band', 'warn_band')

DESCRIPTIONS = {
    'metric': 'det_normalized (det J / (prod d_i L^3), unit-free), det_raw '
              '(|det J|, geometry units^9) or distance (|N| / |grad N|, m); '
              'each has its own <metric>.reject_band and .warn_band',
    'reject_band': 'reject poses whose {metric} is <= this',
    'warn_band': 'flag accepted poses whose {metric} is <= this (>= '
                 '{metric}.reject_band)',
    'leave_factor': 'once flagged, stay flagged until metric > warn_band x '
                    'this (>= 1)',
    'mode': 'filter (drop or hold rejected poses) or flag_only (republish '
            'every pose that could be evaluated, rejected ones too; invalid '
            'ones never)',
    'on_reject': 'drop; hold: republish the last forwarded pose with the '
                 'new stamp; clamp (filter mode): forward the farthest '
                 'admissible pose along the step instead, a hold when there '
                 'is none',
    'check_segment': 'reject a step whose straight segment from the last '
                     'accepted pose crosses det J = 0 (exact check)',
    'allow_escape': 'accept poses inside the reject band that move away '
                    'from the locus',
    'expected_frame_id': 'reject poses in another frame (empty: any)',
}


def band_name(metric, band):
    """Return the parameter name of one metric's band."""
    return f'{metric}.{band}'


def defaults(bands):
    """Return the dynamic parameters and their defaults, in declaring order.

    Parameters
    ----------
    bands : dict
        ``metric -> (reject_band, warn_band)`` defaults
        (:func:`fpm_guard.core.guard.default_bands`).

    Returns
    -------
    dict
        ``name -> (default, description)``.
    """
    base = GuardConfig()
    out = {}
    for f in fields(GuardConfig):
        if f.name in BANDS:
            continue
        out[f.name] = (getattr(base, f.name), DESCRIPTIONS[f.name])
        if f.name == 'metric':
            for metric in METRICS:
                for k, band in enumerate(BANDS):
                    out[band_name(metric, band)] = (
                        float(bands[metric][k]),
                        DESCRIPTIONS[band].format(metric=metric))
    return out


def config(values):
    """Build the validated :class:`GuardConfig` of a set of parameter values.

    Every metric's bands are checked, not only the chosen one's, so that
    switching ``metric`` later cannot meet inconsistent bands.

    Raises
    ------
    ValueError
        Naming the parameters at fault.
    """
    plain = {f.name: values[f.name] for f in fields(GuardConfig)
             if f.name not in BANDS}
    chosen = None
    for metric in METRICS:
        reject, warn = (values[band_name(metric, b)] for b in BANDS)
        try:
            cfg = GuardConfig(**plain, reject_band=reject,
                              warn_band=warn).validated()
        except ValueError as e:
            text = str(e)
            for band in BANDS:          # name the parameters, not fields
                text = text.replace(band, band_name(metric, band))
            raise ValueError(text) from None
        if metric == plain['metric']:
            chosen = cfg
    if chosen is None:          # metric not one of METRICS: its own error
        GuardConfig(**plain).validated()
    return chosen


class OrderFreeParameterService(ParameterService):
    """rclpy's parameter services, with SetParameters order-independent.

    rclpy handles a SetParameters request holding several parameters one
    at a time, each validated against the values before it; so a
    consistent set (``ros2 param load``, a dump written in alphabetical
    order) can fail on a band that only the next parameter makes valid.
    Here the parameters that failed are tried again while any of the
    others succeeded, so a consistent set loads in any order; each
    parameter is still set alone and validated against the values of the
    moment, so the node never holds an inconsistent set, and a single
    parameter that leaves the bands inconsistent is refused.
    """

    def _set_parameters_callback(self, request, response):
        node = self._get_node()
        params = [Parameter.from_parameter_msg(p) for p in request.parameters]
        results = [None] * len(params)
        pending = list(range(len(params)))
        while pending:
            failed = []
            for k in pending:
                try:
                    results[k] = node.set_parameters_atomically([params[k]])
                except ParameterNotDeclaredException as e:
                    results[k] = SetParametersResult(successful=False,
                                                     reason=str(e))
                if not results[k].successful:
                    failed.append(k)
            if len(failed) == len(pending):
                break               # no progress: these stay refused
            pending = failed
        response.results = results
        return response
