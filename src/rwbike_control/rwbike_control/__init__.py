"""LQR, linear MPC and nonlinear MPC strategies, supervisor, criteria and the controller node."""
