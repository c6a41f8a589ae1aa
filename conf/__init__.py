"""Hydra configuration of uavjax, shipped in the wheel as the package `uavjax.conf`."""
