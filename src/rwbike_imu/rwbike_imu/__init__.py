"""Complementary filter for the rwbike IMU: a pure core and its node."""
