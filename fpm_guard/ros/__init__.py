"""The ROS 2 side of fpm_guard: only ROS here, the mathematics is in the core.

:mod:`fpm_guard.ros.parameters` maps ROS parameters onto
:class:`fpm_guard.core.GuardConfig`.
"""
