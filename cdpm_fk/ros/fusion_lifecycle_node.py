"""
fusion_lifecycle_node: the fusion node as a managed (lifecycle) node.

The same logic as ``fusion_node`` (:class:`~cdpm_fk.ros.fusion_node.FusionLogic`),
driven by the ROS 2 lifecycle (``rclpy.lifecycle``) for managed bringup
(nav2_lifecycle_manager, launch_ros ``LifecycleNode``, ``ros2 lifecycle set``):

* **configure**: read and validate the parameters and the robot file, create the
  (lifecycle) publishers.  A bad parameter or robot file is logged (ERROR, one
  line) and the transition returns FAILURE: the node stays *unconfigured*.
* **activate**: subscribe to ``cable_lengths`` / ``cable_angles``, start
  ``/diagnostics``, enable the publishers.
* **deactivate**: unsubscribe, stop diagnostics; the publishers are disabled
  (nothing is published while *inactive*).
* **cleanup**: destroy the publishers and forget all state (back to
  *unconfigured*; a new configure reads the parameters again).
* **shutdown**: release everything from any state.

Run: ``ros2 run cdpm_fk fusion_lifecycle_node --ros-args -p geometry_file:=robot.yaml``
or ``python -m cdpm_fk.ros.fusion_lifecycle_node``; then
``ros2 lifecycle set /fusion_lifecycle_node configure`` and ``activate``.
Parameters, topics and diagnostics: as fusion_node (docs/fusion_node.md).
"""

import sys

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

from .fusion_node import FusionLogic
from ..core import kernels
from .fusion_params import ParameterError
from .qos import DIAGNOSTICS_QOS, POSE_QOS
from .spinning import run_node, usage_text

__all__ = ['FusionLifecycleNode', 'main', 'NODE_NAME']

NODE_NAME = 'fusion_lifecycle_node'


class FusionLifecycleNode(FusionLogic, LifecycleNode):
    """
    Managed fusion node; see the module docstring for the transitions.

    Parameters
    ----------
    node_name : str
    lengths_topic, angles_topic, pose_topic, odom_topic, diagnostics_topic : str
    sensor_qos, pose_qos, diagnostics_qos : QoSProfile
    estimate_fn : callable, optional
    **node_kwargs
        Passed to :class:`rclpy.lifecycle.LifecycleNode`.

    Attributes
    ----------
    last_error : str or None
        The message of the last failed configure.

    """

    def __init__(self, node_name=NODE_NAME, *, lengths_topic='cable_lengths',
                 angles_topic='cable_angles', pose_topic='pose', odom_topic='odom',
                 diagnostics_topic='/diagnostics', sensor_qos=None, pose_qos=POSE_QOS,
                 diagnostics_qos=DIAGNOSTICS_QOS, estimate_fn=None, **node_kwargs):
        super().__init__(node_name, **node_kwargs)
        self._init_fusion(lengths_topic=lengths_topic, angles_topic=angles_topic,
                          pose_topic=pose_topic, odom_topic=odom_topic,
                          diagnostics_topic=diagnostics_topic, sensor_qos=sensor_qos,
                          pose_qos=pose_qos, diagnostics_qos=diagnostics_qos,
                          estimate_fn=estimate_fn)
        self.last_error = None
        self.configured = False
        service = getattr(self, '_service_change_state', None)
        if service is not None:
            service.callback = self._guard_change_state(service.callback)
        self.get_logger().info('unconfigured; waiting for the configure transition')

    def _guard_change_state(self, callback):
        """
        Wrap rclpy's change_state service callback: an invalid transition is a refusal.

        rclpy 7.1 raises ``RCLError: ... Transition is not registered`` out of the
        service callback for a transition that does not start at the current
        state (``activate`` while unconfigured), which ends the spin and the
        process.  A lifecycle manager gets ``success = False`` instead.
        """
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        def guarded(request, response):
            try:
                return callback(request, response)
            except _rclpy.RCLError as e:
                self.get_logger().warning(
                    f'transition {request.transition.id} {request.transition.label!r} '
                    f'refused in state {self._state_machine.current_state[1]!r}: '
                    f'{str(e).split(",")[0]}')
                response.success = False
                return response
        return guarded

    # ------------------------------------------------------------------ transitions
    def on_configure(self, state):
        """Read and validate parameters and robot file; create the publishers."""
        try:
            self._configure()
        except ParameterError as e:
            self.last_error = str(e)
            self.get_logger().error(f'configure failed: {e}')
            return TransitionCallbackReturn.FAILURE
        self.last_error = None
        self._create_outputs(self.create_lifecycle_publisher)
        self.configured = True
        self.get_logger().info(f'configured: {self.geometry.n} cables from '
                               f'{self.geometry.source}, pose on '
                               f'{self._pose_pub.topic_name!r}')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        """Subscribe to the inputs, start diagnostics, enable the publishers."""
        self._create_inputs()
        ret = super().on_activate(state)          # enables the lifecycle publishers
        self._log_start()
        return ret

    def on_deactivate(self, state):
        """Unsubscribe and stop diagnostics; the publishers are disabled."""
        self._destroy_inputs()
        ret = super().on_deactivate(state)
        self.get_logger().info('deactivated: not subscribed, not publishing')
        return ret

    def on_cleanup(self, state):
        """Destroy the publishers and forget the configuration."""
        self._release()
        self.get_logger().info('cleaned up: unconfigured')
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        """Release everything (from any primary state)."""
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state):
        """Release everything; the node goes back to unconfigured."""
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _release(self):
        self._destroy_inputs()
        self._destroy_outputs(self.destroy_lifecycle_publisher)
        self.configured = False


def _help():
    from .fusion_params import PARAMETERS
    return usage_text(NODE_NAME, __doc__.split('\n\n')[0],
                      [(sp.name, sp.default, sp.description) for sp in PARAMETERS])


def main(args=None):
    """Console script ``fusion_lifecycle_node``; returns the exit code (0, or 2)."""
    return run_node(FusionLifecycleNode, name=NODE_NAME, args=args, errors=(ParameterError,),
                    help_text=_help, warmup=kernels.warmup)


if __name__ == '__main__':
    sys.exit(main())
