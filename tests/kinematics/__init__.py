"""Tests of kinematics/: transforms, the arm model, IK, the filter bank, capsules."""
