"""Importers: real recordings (KITTI raw, ROS 2 bags) -> drive logs (docs/importers.md)."""
