"""remus_app: the application layer of remus100-gym, the ``remus`` command line and what only
it uses: the seed paper's study (:mod:`remus_app.study`, ``remus reproduce``), its report
(:mod:`remus_app.report`, the paper's printed numbers in :mod:`remus_app.paper_results`) and
the benchmark runner (:mod:`remus_app.bench`, ``remus bench``).

Layers: :mod:`remus_env` (the simulator and its Gymnasium envs) knows nothing of the other two;
:mod:`surrogates` (the learned models, the model registry, free-run simulation, metrics, the
surrogate env) imports only :mod:`remus_env`; :mod:`remus_app` imports both and nothing imports
it. Importing this package, or :mod:`remus_app.cli`, imports neither torch nor the models: the
commands that need them import them when they run (:mod:`remus_app.requires` turns a missing
optional dependency into a one-line install hint).
"""
