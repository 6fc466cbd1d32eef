"""Simulation of gaits in MuJoCo C: replay under a control law, validation against the full
quadruped's equations, and plots.  Reads gait files and the robot, not the NLP's internals."""
