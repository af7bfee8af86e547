"""
cdpm_fk: forward kinematics of planar cable-driven parallel mechanisms.

The core (this package minus the ``*_node`` / ROS glue modules) is pure numpy
and never imports rclpy::

    from cdpm_fk import Geometry, estimate
    g = Geometry.from_yaml('config/default_robot.yaml')
    est = estimate(g, lengths=L, angles=T)          # est.pose, est.covariance, est.valid
"""

from .bounds import cramer_rao_bound, fisher_information
from .estimators import Estimate, estimate, METHODS, STATUSES
from .geometry import default_geometry_file, Geometry, wrap_angle

__all__ = ['Geometry', 'Estimate', 'estimate', 'METHODS', 'STATUSES', 'cramer_rao_bound',
           'fisher_information', 'default_geometry_file', 'wrap_angle']
