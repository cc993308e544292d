"""surrogates: learned models of the REMUS 100 dynamics (NARX multi-output GP, RNN baselines),
free-run simulation, metrics and the surrogate env, plus the ``remus`` command line.

Imports only the public parts of :mod:`remus_env`; torch is imported lazily. Importing the
package registers ``Remus100Surrogate-v0`` (:mod:`surrogates.surrogate_env`, with a native
vector entry point, :mod:`surrogates.surrogate_vector_env`).
"""

from gymnasium.envs import registration as _registration

__version__ = "0.1.0"

if "Remus100Surrogate-v0" not in _registration.registry:
    _registration.register(
        id="Remus100Surrogate-v0",
        entry_point="surrogates.surrogate_env:SurrogateEnv",
        vector_entry_point="surrogates.surrogate_vector_env:SurrogateVectorEnv",
        max_episode_steps=200,
    )
