"""remus_env: the REMUS 100 AUV (Prestero 2001) as Gymnasium environments, plus the tools to
excite it and record identification datasets.

Importing the package registers ``Remus100-v0`` (single env, with a native vector entry point).
"""

from pathlib import Path as _Path

from . import compile_cache as _compile_cache

_compile_cache.configure(_Path(__file__).parent)  # before any kernel is defined
_compile_cache.announce_compiles()

from gymnasium.envs.registration import register, registry  # noqa: E402

from .params import PARAMETER_SETS, Remus100Params, resolve_params  # noqa: E402
from .simulator import COMMAND_NAMES, OBSERVATION_NAMES, Remus100Simulator  # noqa: E402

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
