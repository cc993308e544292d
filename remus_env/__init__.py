"""remus_env: the REMUS 100 AUV (Prestero 2001) as Gymnasium environments, plus the tools to
excite it and record identification datasets.

Importing the package registers ``Remus100-v0`` (single env, with a native vector entry point).
"""

from gymnasium.envs.registration import register, registry

from .params import PARAMETER_SETS, Remus100Params, resolve_params
from .simulator import COMMAND_NAMES, OBSERVATION_NAMES, Remus100Simulator

try:  # the one version is pyproject.toml's
    from importlib.metadata import PackageNotFoundError as _NotFound
    from importlib.metadata import version as _version

    __version__ = _version("remus100-gym")
except _NotFound:  # pragma: no cover - running from a checkout that was never installed
    __version__ = "0+unknown"

__all__ = [
    "PARAMETER_SETS",
    "Remus100Params",
    "resolve_params",
    "Remus100Simulator",
    "OBSERVATION_NAMES",
    "COMMAND_NAMES",
    "__version__",
]

if "Remus100-v0" not in registry:
    register(
        id="Remus100-v0",
        entry_point="remus_env.env:Remus100Env",
        vector_entry_point="remus_env.vector_env:Remus100VectorEnv",
        max_episode_steps=1000,
    )
