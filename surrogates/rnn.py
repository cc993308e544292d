"""The recurrent-network baselines under their first import path: :mod:`surrogates.networks`
(one module per network) re-exported here."""

from .networks import (
    F32,
    F64,
    GRU,
    RNN1,
    RNN2,
    GRUConfig,
    ParamLayout,
    RNN1Config,
    RNN2Config,
    _LMNetwork,
    _Network,
    mlp,
    one_thread,
)

__all__ = ["F32", "F64", "GRU", "GRUConfig", "RNN1", "RNN1Config", "RNN2", "RNN2Config", "ParamLayout", "_LMNetwork",
           "_Network", "mlp", "one_thread"]
