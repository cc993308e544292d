"""bench_path_mpc.py refuses a model folder that is not there with one clear error."""

from __future__ import annotations

import pytest
from helpers import load_script


def test_bench_path_mpc_rejects_a_missing_model(tmp_path) -> None:
    with pytest.raises(SystemExit, match=r"^bench_path_mpc: .*nosuch"):
        load_script("benchmarks/bench_path_mpc.py").main(["--model", str(tmp_path / "nosuch")])
