"""Raw channel series: what every reader (CSV, MATLAB, ROS 2 bag) returns, before any cleaning.

A :class:`Series` is one scalar signal as the log holds it: its own time stamps (seconds, not
necessarily uniform, sorted or unique) and its values (NaN where the log has a hole). Readers
return ``dict[str, Series]`` keyed by the *source key* a mapping file names in ``from``: a CSV
column name, a MATLAB variable (``"var"`` or ``"var[:, 2]"``-style column access is the reader's
business), or ``"topic:field.path"`` for a bag message field. The timeline code
(:mod:`remus_io.timeline`) turns a set of series into a uniformly sampled, segmented dataset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Series:
    """One raw scalar signal.

    :param key: the source key it was read from (column, variable or ``topic:field.path``)
    :param t: time stamps [s] (n,), float64, as logged (may jitter, repeat, jump or go back)
    :param values: the values (n,), float64, in the log's unit; NaN marks a missing value
    """

    key: str
    t: np.ndarray
    values: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=np.float64).reshape(-1)
        v = np.asarray(self.values, dtype=np.float64).reshape(-1)
        if t.shape != v.shape:
            raise ValueError(f"series {self.key!r}: {t.size} time stamps but {v.size} values")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "values", v)

    def __len__(self) -> int:
        return int(self.t.size)
