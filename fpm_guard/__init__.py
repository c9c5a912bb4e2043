"""fpm_guard: a singularity guard for Gough-Stewart platforms.

``fpm_guard.core`` holds the mathematics (numpy only), ``fpm_guard.cli`` the
designers' command line and ``fpm_guard.node`` the ROS 2 guard node.
"""

__version__ = '0.1.0'
