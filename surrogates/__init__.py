"""surrogates: learned models of the REMUS 100 dynamics (NARX multi-output GP, RNN baselines),
free-run simulation, metrics and the surrogate env. The ``remus`` command line is
:mod:`remus_app`.

Imports only the public parts of :mod:`remus_env`; importing the package itself does not import
torch. Importing the
package registers ``Remus100Surrogate-v0`` (:mod:`surrogates.surrogate_env`, with a native
vector entry point, :mod:`surrogates.surrogate_vector_env`).
"""

from gymnasium.envs import registration as _registration

try:  # the one version is pyproject.toml's
    from importlib.metadata import PackageNotFoundError as _NotFound
    from importlib.metadata import version as _version

    __version__ = _version("remus100-gym")
except _NotFound:  # pragma: no cover - running from a checkout that was never installed
    __version__ = "0+unknown"

if "Remus100Surrogate-v0" not in _registration.registry:
    _registration.register(
        id="Remus100Surrogate-v0",
        entry_point="surrogates.surrogate_env:SurrogateEnv",
        vector_entry_point="surrogates.surrogate_vector_env:SurrogateVectorEnv",
        max_episode_steps=200,
    )
