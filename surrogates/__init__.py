"""surrogates: learned models of the REMUS 100 dynamics (NARX multi-output GP, RNN baselines),
free-run simulation, metrics and the surrogate env, plus the ``remus`` command line.

Imports only the public parts of :mod:`remus_env`; torch is imported lazily.
"""

__version__ = "0.1.0"
