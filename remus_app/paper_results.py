"""The seed paper's printed results, as data, for the report to set beside ours.

Ariza Ramirez et al. (2021), Tables 3 (RMSE), 4 (MAE) and 5 ("PRESS", our ``sse``), as copied in
``docs/paper-protocol.md`` section 4.2. Units are not stated in the paper. The printed
"standard deviation" rows are sample variances (protocol section 4.2, observation 1) and are
not reproduced here; :func:`sample_std` recomputes the standard deviations from the eight
values. RNN1's experiment-8 MAE (0.319 > its RMSE 0.0202) is almost certainly a typo in the
paper; it is kept as printed.
"""

from __future__ import annotations

import numpy as np

#: ``PAPER[metric][model]`` = the eight per-experiment values (experiments 1..8)
PAPER: dict[str, dict[str, tuple[float, ...]]] = {
    "rmse": {
        "mogp": (1.85e-2, 1.48e-2, 1.69e-2, 2.31e-2, 2.88e-2, 1.18e-2, 1.46e-2, 2.64e-2),
        "rnn1": (5.27e-2, 1.76e-2, 1.34e-2, 5.12e-2, 3.59e-2, 1.68e-2, 3.09e-2, 2.02e-2),
        "rnn2": (6.34e-2, 6.96e-2, 3.83e-2, 5.12e-2, 4.07e-2, 2.60e-2, 2.70e-2, 3.45e-2),
    },
    "mae": {
        "mogp": (1.19e-2, 9.51e-3, 1.20e-2, 1.59e-2, 1.78e-2, 8.43e-3, 9.92e-3, 2.21e-2),
        "rnn1": (2.04e-2, 1.00e-2, 8.87e-3, 3.32e-2, 2.08e-2, 9.67e-3, 1.82e-2, 3.19e-1),
        "rnn2": (3.51e-2, 4.02e-2, 2.07e-2, 3.03e-2, 2.36e-2, 1.48e-2, 1.45e-2, 1.60e-2),
    },
    "sse": {
        "mogp": (4.69e-1, 2.61e-1, 4.54e-1, 9.58e-1, 1.10, 1.54e-1, 2.48e-1, 1.18),
        "rnn1": (7.89, 5.41e-1, 2.14e-1, 4.15, 2.03, 4.78e-1, 2.12, 6.67e-1),
        "rnn2": (4.33, 9.96, 1.68, 2.91, 2.22, 8.60e-1, 1.00, 1.50),
    },
}

#: the averages as printed in the paper (arithmetic means of the eight values, within rounding)
PAPER_AVERAGE: dict[str, dict[str, float]] = {
    "rmse": {"mogp": 1.94e-2, "rnn1": 2.98e-2, "rnn2": 4.38e-2},
    "mae": {"mogp": 1.35e-2, "rnn1": 5.50e-2, "rnn2": 2.44e-2},
    "sse": {"mogp": 6.03e-1, "rnn1": 2.26, "rnn2": 3.06},
}

#: the models the paper compares, in its column order
PAPER_MODELS = ("mogp", "rnn1", "rnn2")


def paper_value(metric: str, model: str, experiment: int) -> "float | None":
    """The paper's value for ``experiment`` (1..8), or None where the paper has none."""
    values = PAPER.get(metric, {}).get(model)
    return None if values is None or not 1 <= experiment <= len(values) else values[experiment - 1]


def sample_std(metric: str, model: str) -> "float | None":
    """Sample (n - 1) standard deviation of the paper's eight values."""
    values = PAPER.get(metric, {}).get(model)
    return None if values is None else float(np.std(values, ddof=1))
