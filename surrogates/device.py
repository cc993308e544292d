"""Where a model computes: the ``device=`` of every model kind, the surrogate env and the planners.

Every model kind takes ``device`` (a string such as ``"cpu"``, ``"cuda"``, ``"cuda:1"``, or a
:class:`torch.device`; default ``"cpu"``) and has ``model.device`` and ``model.to(device)``.
:func:`resolve_device` is the one place a device is checked; it sets nothing global (no
``torch.set_default_device``, no default dtype): the models create each tensor on their own
device explicitly, so a program can hold models on several devices at once.

Decisions:

- **CPU is the default**, everywhere; results on the CPU are those of the code before devices
  existed, bit for bit (the same operations in the same order).
- **Dtype policy**: the Gaussian processes (exact, PITC, FITC, the grey-box's residual GP) are
  float64 on every device: their Cholesky factors of K_y at paper size (n = 3984, noise at its
  1e-6 floor) lose positive definiteness in float32. RNN1 and RNN2 are float64 too
  (Levenberg-Marquardt solves normal equations of condition ~1e10); the GRU is float32 (Adam,
  as ``torch.nn`` trains it) on every device; their ensembles keep their network's dtype. A
  device never changes a dtype.
- **Random numbers** are drawn on the CPU (training starts, Monte Carlo particles, the GRU's
  batches) from CPU ``torch.Generator`` s and moved to the device, so a seed gives the same
  draws on every device.
- **What crosses the boundary**: a model's public methods accept NumPy arrays or tensors on
  any device; ``predict``/``predict_mean``/``mean_jacobian`` return tensors on the model's
  device; the methods that return NumPy arrays (``one_step``, ``free_run``, ``step_hidden``,
  the propagator, ``simulate``, ``rollout``, the surrogate env) copy to the host.
- **Saving and loading**: tensors are saved from the host (``tensors.pt`` holds CPU tensors),
  ``model.json`` records the device the model was trained on (``training.device``, for the
  record only) and a model always loads on the CPU (``torch.load(map_location="cpu")``);
  ``registry.load(dir, device=...)`` or ``model.to(device)`` moves it.
- **Errors**: a device torch does not know, or a CUDA (MPS) device when none is available,
  raises :class:`DeviceError` (a ``ValueError``) naming it, e.g. ``--device cuda: no CUDA device
  is available (torch.cuda.is_available() is False)``; the command line prints that line and
  exits with status 2.
"""

from __future__ import annotations

from typing import Union

import torch

#: what a ``device=`` argument may be
DeviceLike = Union[str, torch.device]

#: the dtype of every Gaussian-process tensor, on every device
GP_DTYPE = torch.float64


class DeviceError(ValueError):
    """A device that torch does not know or that this machine does not have."""


def resolve_device(device: "DeviceLike | None" = "cpu", name: str = "device") -> torch.device:
    """The :class:`torch.device` of ``device``, checked to exist on this machine.

    ``"cuda"`` without an index is the current CUDA device (``cuda:0`` unless a program chose
    another). ``None`` is the CPU. Nothing global is set.

    :param device: ``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"mps"``, ``"meta"`` (shapes only, for
        tests), a :class:`torch.device`, or None
    :param name: what the caller calls the argument, for the message (``"--device"`` on the
        command line)
    :raises DeviceError: an unknown device, or one that is not available
    """
    if device is None:
        return torch.device("cpu")
    if not isinstance(device, (str, torch.device)):
        raise DeviceError(f"{name} must be a string such as 'cpu' or 'cuda', or a torch.device; "
                          f"got {type(device).__name__}")
    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError):
        raise DeviceError(f"{name} {device}: not a torch device (use cpu, cuda or cuda:N)") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise DeviceError(f"{name} {device}: no CUDA device is available (torch.cuda.is_available() is False)")
        count = torch.cuda.device_count()
        index = torch.cuda.current_device() if dev.index is None else dev.index
        if index >= count:
            raise DeviceError(f"{name} {device}: this machine has {count} CUDA device(s), cuda:0 to cuda:{count - 1}")
        return torch.device("cuda", index)
    if dev.type == "mps":
        mps = getattr(torch.backends, "mps", None)
        if mps is None or not mps.is_available():
            raise DeviceError(f"{name} {device}: no MPS device is available (torch.backends.mps.is_available() "
                              f"is False)")
    elif dev.type not in ("cpu", "meta"):
        raise DeviceError(f"{name} {device}: device type {dev.type!r} is not supported (use cpu, cuda or cuda:N)")
    return dev


def available_devices() -> list[str]:
    """The devices this machine can compute on: ``["cpu"]``, plus ``"cuda"`` when a CUDA device is
    available (for benchmarks that time every device)."""
    return ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def host(t: torch.Tensor) -> torch.Tensor:
    """``t`` on the CPU (the tensor itself when it is there already: no copy).

    :param t: a tensor on any device
    """
    return t if t.device.type == "cpu" else t.cpu()


def synchronize(device: torch.device) -> None:
    """Wait for the work queued on ``device`` (CUDA runs asynchronously; a timer must wait for
    it); nothing on the CPU.

    :param device: the device of the timed work
    """
    if device.type == "cuda":
        torch.cuda.synchronize(device)
