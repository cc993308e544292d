"""Recurrent-network baselines of the seed paper (RNN1, RNN2) and a modern GRU baseline.

All three work in the MOGP's scaled units (one [-1, 1] min-max scaler per variable from the
training data, :class:`surrogates.narx.Scaler`) and share one free-run API, the one
:func:`surrogates.simulate.simulate` runs for models without ``predict``::

    out = model.free_run(commands_scaled (n, 3), initial_velocities_scaled (L, 6))  # (n, 6)

where ``L = model.init_window = narx.max_lag`` (3) and rows ``< L`` of ``out`` are the given
true velocities, so the metrics start where the MOGP's do (``docs/paper-protocol.md``
section 5, item 18). A free run never raises on blown-up values: it returns them (inf, NaN
or huge) and ``simulate`` reports ``diverged``.

- :class:`RNN1` (protocol item 21, ``model.rnn1``): NARX MLP on the 27-value regressor
  [v_{k-1..k-3}, c_{k-1..k-3}] of :func:`surrogates.narx.regressors`, two logistic-sigmoid
  hidden layers (20 + 20), linear output (6); trained series-parallel (one step ahead) with
  Levenberg-Marquardt (:mod:`surrogates.rnn_lm`); evaluated in free run (own outputs fed
  back through the same lag layout).
- :class:`RNN2` (item 22, ``model.rnn2``): Elman network, h_k = sigmoid(W_x c + W_h h_{k-1}
  + b), y_k = W_o h_k + b_o, 40 hidden units; Levenberg-Marquardt through time on the whole
  training sequence (residuals = simulated outputs minus truth). The Jacobian of the unrolled
  recursion is exact, by forward sensitivities (:meth:`RNN2.sequence_jacobian`, O(T) cost);
  plain autograd of the unrolled sequence gives the same matrix (checked in the tests) but
  costs O(T^2): ~10 s (``jacfwd``) to ~30 s (``jacrev``) per Jacobian at paper size, against
  ~0.7 s, which would make 200 LM epochs take hours.
- :class:`GRU` [ours]: ``torch.nn.GRU`` on [c, previous predicted velocity], 64 hidden units,
  linear head; Adam with truncated backpropagation through time on a multi-step free-run loss.

Sizes: the input and output layers are the training records' numbers of outputs D and inputs
n_in (``narx.n_outputs`` / ``narx.n_inputs``, set by ``fit``; REMUS: 6 velocities and 3 commands,
the shapes above). A record with gaps (``meta["segments"]``) is trained on segment by segment,
each as a record of its own (a segment too short for the lags and a validation block is skipped).

Choices shared by the three [ours]:

- Command indexing follows ``NARXConfig.command_lags``: step k sees c_{k-1} (``"previous"``,
  paper eq. 3.16; commands are held from t_k so c_k cannot act on v_k) or c_k (``"current"``).
  RNN2 and the GRU use one command lag (they carry their own memory); ``input_lags`` only
  sets the initialisation window there.
- Initial state of RNN2 and the GRU: a learned map from the true velocities of the
  initialisation window to the hidden state at step L - 1, trained jointly with the rest
  (RNN2: h = sigmoid(A v_{L-1} + a); GRU: h = tanh(E [v_0 .. v_{L-1}] + e)).
- Data division: the last ``val_fraction`` (15 %) of every training record is held out as
  one block (MATLAB ``divideblock``; MATLAB's default would be random 70/15/15). RNN1 stops
  early on the one-step error of that block (``trainlm``); RNN2 on the free-run error of the
  block; the GRU keeps the epoch with the best free-run error.
- Restarts: ``restarts`` trainings seeded ``seed, seed + 1, ...``; the one with the lowest
  free-run MSE on the validation blocks (the network simulated from the start of each
  record) is kept.

Devices (:mod:`surrogates.device`): ``RNN1(config, device="cuda")`` and the others keep their
weights and training records on that device; the dtypes do not change with it (RNN1 and RNN2
float64: Levenberg-Marquardt's normal equations need it; the GRU float32). The initial weights
and the GRU's batch indices are drawn from a CPU ``torch.Generator`` and moved, so a seed gives
the same start on every device; ``free_run``, ``one_step`` and the step API return NumPy
arrays (copied to the host). These networks are small (20-64 units) and their recurrences
are chains of small operations: a GPU pays mainly for RNN1's batched Jacobians and large
batches of free runs (the planners' candidates), not for one free run.

One module per network: :mod:`~surrogates.networks.rnn1`, :mod:`~surrogates.networks.rnn2`,
:mod:`~surrogates.networks.gru`, on :mod:`~surrogates.networks.base`; their deep ensembles
(K members with Gaussian heads, a predictive variance) in :mod:`~surrogates.networks.ensemble`.
"""

from .base import F32, F64, ParamLayout, _LMNetwork, _Network, one_thread
from .ensemble import GRUEnsemble, GRUEnsembleConfig, RNN1Ensemble, RNN1EnsembleConfig
from .gru import GRU, GRUConfig
from .rnn1 import RNN1, RNN1Config, mlp
from .rnn2 import RNN2, RNN2Config

__all__ = ["F32", "F64", "GRU", "GRUConfig", "GRUEnsemble", "GRUEnsembleConfig", "RNN1Ensemble",
           "RNN1EnsembleConfig", "RNN1", "RNN1Config", "RNN2", "RNN2Config", "ParamLayout", "_LMNetwork",
           "_Network", "mlp", "one_thread"]
