"""Physical model of the reaction-wheel bicycle robot, sensor models and the simulated plant node."""
