"""Partial affordance labels from trajectories (paper 3.1; docs/labels.md).

features (angular speed / curvature) -> sync (drives onto one reference) -> hdphmm (weak-limit
sticky HDP-HMM) -> actions (states -> straight / left / right) -> partial (per-frame labels)
-> labelset (files the trainer reads: read_labels).  pipeline ties them together for
`tracenet label`.
"""
