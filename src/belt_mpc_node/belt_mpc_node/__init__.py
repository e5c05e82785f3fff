"""MPC controller node (belt_mpc): successive-linearisation MPC on OSQP, as a lifecycle node."""
