"""The synthetic campus: procedural roads, runs of a robot, rendered frames, complete truth.

Entry points: `train.sim.campus.generate` (and `tracenet sim`), `train.sim.handbuilt` for
worlds from an explicit road graph. See docs/synthetic-campus.md.
"""
