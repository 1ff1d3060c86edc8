"""Grasps in other projects' formats: `acronym` (ACRONYM's h5 layout, read by Contact-GraspNet,
GraspGen and 6-DoF GraspNet). Each module converts arrays and rows both ways; reading a dataset
folder and the command line are `app`'s."""
