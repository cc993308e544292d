"""The ``remus`` parser class and the checked argument types of its options.

Every user error of the command line is one line on stderr, ``remus <command>: <message>``,
and exit status 2 (:func:`remus_app.cli.main`). :class:`RemusArgumentParser` makes argparse's own
errors (an unknown option, a missing required one, a value its ``type=`` refuses) that line: it
raises :class:`~remus_app.requires.UsageError` named after the sub-command's ``prog`` instead of
printing the usage and exiting. ``--help`` and ``--version`` are unchanged.

The ``type=`` functions below refuse, at parse time and before any work, the values that would
otherwise end in a traceback deep in the simulator or the models, or be accepted silently (a
negative seed, a zero split, a negative number of inducing points, ``nan``). They raise
:class:`argparse.ArgumentTypeError`, which argparse reports as ``argument --NAME: <message>``.
Nothing here imports torch or the models.
"""

from __future__ import annotations

import argparse
import math
from typing import Callable, NoReturn

from remus_env.experiments import MAX_RECORD_SECONDS

from .requires import UsageError

#: largest seed accepted (the seeds go to numpy and torch generators: 32 bits everywhere)
MAX_SEED = 2**32 - 1


class RemusArgumentParser(argparse.ArgumentParser):
    """An :class:`argparse.ArgumentParser` whose errors are one line: :meth:`error` raises
    :class:`~remus_app.requires.UsageError` ``"<prog>: <message>"`` (``prog`` is ``remus`` or
    ``remus <command>``; sub-parsers made through ``add_subparsers`` are of this class too)."""

    def error(self, message: str) -> NoReturn:
        """Raise the one-line :class:`~remus_app.requires.UsageError` for ``message``.

        :param message: argparse's description of the problem
        """
        raise UsageError(f"{self.prog}: {' '.join(message.split())}")


class _RenamedOption(argparse.Action):
    """An option that was renamed: using it is the one-line usage error naming the new spelling."""

    def __init__(self, option_strings: "list[str]", dest: str, new: str = "", **kwargs: object) -> None:
        self.new = new
        super().__init__(option_strings, dest, nargs="?", help=argparse.SUPPRESS)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: object,
                 option_string: "str | None" = None) -> None:
        raise UsageError(f"{parser.prog}: {option_string} is not an option; use {self.new}")


def renamed(parser: argparse.ArgumentParser, old: str, new: str) -> None:
    """Refuse the old spelling ``old`` of the option ``new`` (hidden from ``--help``): ``remus
    sweep --kind rnn1`` is ``remus sweep: --kind is not an option; use --model``, exit status 2.
    One flag vocabulary: the model kind is ``--model`` in every sub-command.

    :param parser: the sub-command's parser
    :param old: the old option string
    :param new: the option that replaces it
    """
    parser.add_argument(old, action=_RenamedOption, new=new, dest=f"_renamed_{old.strip('-')}")


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None


def int_at_least(low: int, high: "int | None" = None) -> Callable[[str], int]:
    """A ``type=`` for whole numbers in ``[low, high]`` (no upper bound when ``high`` is None).

    :param low: the smallest value accepted
    :param high: the largest value accepted, or None
    """

    def check(text: str) -> int:
        value = _integer(text)
        if value < low or (high is not None and value > high):
            span = f">= {low}" if high is None else f"in {low}..{high}"
            raise argparse.ArgumentTypeError(f"must be a whole number {span}, got {text!r}")
        return value

    check.__name__ = f"int_at_least_{low}"
    return check


#: ``type=`` for counts that must be at least one (epochs, restarts, lags, jobs, threads, ...)
positive_int = int_at_least(1)
#: ``type=`` for seeds: 0 .. :data:`MAX_SEED`
seed = int_at_least(0, MAX_SEED)
#: ``type=`` for Monte Carlo particles (a variance needs two)
particles = int_at_least(2, 1_000_000)
#: ``type=`` for the members of a deep ensemble (one member has no spread)
ensemble_size = int_at_least(2, 1_000)


def fraction(text: str) -> float:
    """``type=`` for a fraction of a record strictly between 0 and 1 (``--split``,
    ``--train-fraction``).

    :param text: the option's value
    """
    value = _number(text)
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"must be a fraction strictly between 0 and 1, got {text!r}")
    return value


def positive_seconds(high: float) -> Callable[[str], float]:
    """A ``type=`` for a finite duration in seconds, > 0 and <= ``high``.

    :param high: the largest value accepted [s]
    """

    def check(text: str) -> float:
        value = _number(text)
        if not 0.0 < value <= high:
            raise argparse.ArgumentTypeError(f"must be > 0 and <= {high:g} s, got {text!r}")
        return value

    check.__name__ = "seconds"
    return check


#: ``type=`` for ``remus collect --record-seconds``
record_seconds = positive_seconds(MAX_RECORD_SECONDS)
#: ``type=`` for ``remus collect --sample-time`` (whether it is a multiple of the simulator's
#: control period is the collector's rule, checked by :func:`remus_env.collect.collect_batch`)
sample_time = positive_seconds(MAX_RECORD_SECONDS)


def experiment_number(text: str) -> int:
    """``type=`` for one paper experiment number, 1..8.

    :param text: the option's value
    """
    from remus_env.experiments import EXPERIMENT_NAMES

    value = _integer(text)
    if value not in EXPERIMENT_NAMES:
        raise argparse.ArgumentTypeError(f"experiments are 1..8, got {text!r}")
    return value


def experiment_list(text: str) -> list[int]:
    """``type=`` for ``remus collect --experiment``: ``all``, one number 1..8 or a comma list.

    :param text: the option's value
    """
    from remus_env.experiments import EXPERIMENT_NAMES

    if text.strip().lower() == "all":
        return sorted(EXPERIMENT_NAMES)
    try:
        numbers = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be 1..8, a comma list such as 1,4,8 or 'all', got {text!r}") from None
    bad = [n for n in numbers if n not in EXPERIMENT_NAMES]
    if bad or not numbers:
        raise argparse.ArgumentTypeError(f"unknown experiment(s) {bad or text!r}; choose from 1..8 or 'all'")
    if len(set(numbers)) < len(numbers):
        raise argparse.ArgumentTypeError(f"experiment listed twice in {text!r}")
    return numbers


#: the ``--experiment`` values of ``remus collect`` that are not paper experiments: closed-loop
#: control episodes (:mod:`remus_env.control_data`) and the standard manoeuvres
#: (:mod:`remus_env.manoeuvres`)
FAMILIES = ("control", "manoeuvres")


def experiment_spec(text: str) -> "list[int] | str":
    """``type=`` for ``remus collect --experiment``: one of :data:`FAMILIES` (returned as that
    name), or what :func:`experiment_list` takes (``all``, 1..8, a comma list).

    :param text: the option's value
    """
    word = text.strip().lower()
    if word in FAMILIES:
        return word
    try:
        return experiment_list(text)
    except argparse.ArgumentTypeError as e:
        also = " or ".join(repr(f) for f in FAMILIES)
        raise argparse.ArgumentTypeError(f"{e}; besides 1..8 and 'all', --experiment takes {also}") from None


def parameter_set(text: str) -> str:
    """``type=`` for ``remus collect --params``: a name the simulator's parameter sets know
    (:func:`remus_env.params.resolve_params` decides, and its message names the known sets).

    :param text: the option's value
    """
    from remus_env.params import resolve_params

    try:
        resolve_params(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def split_fraction(text: str) -> float:
    """``type=`` for ``remus train --split``: the training fraction of each record, in (0, 1];
    1 means the whole records (data collected for training only, such as the control episodes,
    that have no validation part).

    :param text: the option's value
    """
    value = _number(text)
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be a fraction > 0 and <= 1 (1: whole records), got {text!r}")
    return value
