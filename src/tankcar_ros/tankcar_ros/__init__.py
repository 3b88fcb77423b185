"""ROS 2 plumbing shared by the tankcar nodes; knows nothing of the tank car, track or controller.

Modules: :mod:`~tankcar_ros.cdr` (raw-CDR ``JointState`` codec and stamps,
no rclpy), :mod:`~tankcar_ros.executor` (:class:`~tankcar_ros.executor.LeanExecutor`,
:class:`~tankcar_ros.executor.StopFlag`), :mod:`~tankcar_ros.qos` (graph QoS,
waits for peers and acknowledgements), :mod:`~tankcar_ros.process`
(discovery default, :func:`~tankcar_ros.process.run_node`), :mod:`~tankcar_ros.blas`
(OpenBLAS on one thread in every node), :mod:`~tankcar_ros.errors`,
:mod:`~tankcar_ros.configfile` (the one reader of the YAML config files, plain YAML, no rclpy).
``tankcar_track``, ``tankcar_lqr`` and ``tankcar_sim`` depend on it, so
their nodes share one codec and one spin loop.
"""

__all__ = ['blas', 'cdr', 'configfile', 'errors', 'executor', 'process', 'qos', 'silence']
