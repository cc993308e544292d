"""Datasets from your own vehicle's logs: CSV/TSV, MATLAB and ROS 2 bag import and export.

Readers turn a file into raw channel series (time stamps + values, each at its own rate); a
mapping says which series is which dataset channel, in what unit and role; the timeline code
cleans, aligns and resamples them into a :class:`remus_env.dataset.Dataset` (schema 2, source
``"log"``), split into segments at gaps. Imports only :mod:`remus_env`.
"""
