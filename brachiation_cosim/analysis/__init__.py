"""Controllability and linearization analysis of the brachiation robot.

- :mod:`.linear`: plain functions on (A, B) pairs: discretizations, controllability rank with a
  stated tolerance and scaling, the PBH test, reachability Gramians of time-varying discrete
  systems, the robot's equilibria and discrete LQR designs on them.
- :mod:`.linearizations`: the three linearizations (analytic, FMU directional derivatives,
  finite differences through the FMU) compared along a trajectory.
- :mod:`.trajectory`: reading and validating ``trajectory.csv``, or producing a trajectory.
- :mod:`.report`: the ``brachiation-cosim analyze`` sub-command (report.md/html, analysis.json).
"""
