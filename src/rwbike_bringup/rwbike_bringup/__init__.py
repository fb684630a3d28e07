"""The rwbike command, parameter files and launch file for the rwbike workspace."""
