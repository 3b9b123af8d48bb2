"""The rclpy nodes of the stack (see README "The node stack")."""

from r2r_control.ros import early_signals as _early_signals

if _early_signals.is_node_process():
    _early_signals.install()      # before the heavy imports of the node modules
