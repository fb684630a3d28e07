"""The rwbike command, parameter files and launch file for the rwbike workspace.

Its modules, and which one to open for each behaviour: docs/architecture.md.
"""
