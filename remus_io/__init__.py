"""Datasets from your own vehicle's logs: CSV/TSV, MATLAB and ROS 2 bag import and export.

Readers turn a file into raw channel series (time stamps + values, each at its own rate); a
mapping says which series is which dataset channel, in what unit and role; the timeline code
cleans, aligns and resamples them into a :class:`remus_env.dataset.Dataset` (schema 2, source
``"log"``), split into segments at gaps. Imports only :mod:`remus_env`.
"""

from .api import FORMATS, detect_format, export_dataset, import_log, read_log
from .export import export_csv, export_mat
from .mapping import ChannelSpec, Cleaning, LogError, Mapping, MappingError, dump_toml, load_mapping
from .matlab import read_mat
from .series import Series
from .tabular import read_table
from .timeline import build_dataset
from .units import UnitError, to_si

__all__ = [
    "FORMATS",
    "ChannelSpec",
    "Cleaning",
    "LogError",
    "Mapping",
    "MappingError",
    "Series",
    "UnitError",
    "build_dataset",
    "detect_format",
    "dump_toml",
    "export_csv",
    "export_dataset",
    "export_mat",
    "import_log",
    "load_mapping",
    "read_log",
    "read_mat",
    "read_table",
    "to_si",
]
