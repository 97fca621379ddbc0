"""Authoring: a robot spec from a URDF, a robot check, and task files tuned on the kinematic twin."""
