"""fpm_guard: a singularity guard for Gough-Stewart platforms.

``fpm_guard.core`` holds the mathematics (numpy only, no ROS),
``fpm_guard.cli`` the designers' command line and ``fpm_guard.ros`` the
ROS 2 side (only ROS there): the guard node, its parameters, transport,
wire format and demo client.  Imports point one way: cli and ros -> core.
"""

__version__ = '0.1.0'
