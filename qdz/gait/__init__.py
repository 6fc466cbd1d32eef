"""The gait: specs, Bezier outputs, collocation, the HZD gait NLP, its initial guess, and gait
files.  Knows the robot and the solver's types, not simulation."""
