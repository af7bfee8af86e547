"""
cdpm_fk: forward kinematics of planar cable-driven parallel mechanisms.

Layers (each imports only the ones before it):

- :mod:`cdpm_fk.core`: geometry, estimators and their compiled kernels, the
  Cramer-Rao bound, integrity, tracking; numpy and numba only, never rclpy nor
  a ROS message package (``test/test_core_no_rclpy.py`` asserts it);
- :mod:`cdpm_fk.sim`: the sensor and fault model, trajectories;
- :mod:`cdpm_fk.ros`: the nodes, their parameters, message conversions, QoS,
  spinning;
- :mod:`cdpm_fk.tools`: the demo and the simulation study (command lines).

The public API is re-exported here::

    from cdpm_fk import Geometry, estimate
    g = Geometry.from_yaml('config/default_robot.yaml')
    est = estimate(g, lengths=L, angles=T)          # est.pose, est.covariance, est.valid
"""

from .core.bounds import cramer_rao_bound, fisher_information
from .core.estimators import Estimate, estimate, METHODS, STATUSES
from .core.geometry import default_geometry_file, Geometry, wrap_angle

__all__ = ['Geometry', 'Estimate', 'estimate', 'METHODS', 'STATUSES', 'cramer_rao_bound',
           'fisher_information', 'default_geometry_file', 'wrap_angle']
