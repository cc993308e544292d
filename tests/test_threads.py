"""The thread policy of the ``remus`` command (remus_app.threads): passive OpenMP waits always,
one thread when the load average says the cores are taken, and every override respected."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from remus_app import threads

ROOT = Path(__file__).resolve().parent.parent


def test_idle_cores_keep_their_threads_and_wait_passively() -> None:
    assert threads.policy({}, load=0.2, cpus=2) == {"OMP_WAIT_POLICY": "PASSIVE"}


@pytest.mark.parametrize("load,cpus,expected", [(1.49, 2, False), (1.5, 2, True), (7.0, 8, False), (7.6, 8, True),
                                                (5.0, 1, False)])
def test_busy_means_the_cores_are_taken(load: float, cpus: int, expected: bool) -> None:
    assert threads.busy(load, cpus) is expected


def test_busy_cores_get_one_thread_everywhere() -> None:
    got = threads.policy({}, load=2.1, cpus=2)
    assert got == {"OMP_WAIT_POLICY": "PASSIVE", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                   "NUMBA_NUM_THREADS": "1"}


def test_the_users_variables_and_choice_win() -> None:
    env = {"OMP_NUM_THREADS": "2", "OMP_WAIT_POLICY": "ACTIVE"}
    assert threads.policy(env, load=4.0, cpus=2) == {"MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    assert threads.policy({"REMUS_THREADS": "all"}, load=4.0, cpus=2) == {"OMP_WAIT_POLICY": "PASSIVE"}
    assert threads.policy({"REMUS_THREADS": "3"}, load=0.0, cpus=2)["OMP_NUM_THREADS"] == "3"


@pytest.mark.parametrize("bad", ["0", "-1", "two", "1.5"])
def test_a_bad_choice_is_refused(bad: str) -> None:
    with pytest.raises(ValueError, match="REMUS_THREADS"):
        threads.policy({"REMUS_THREADS": bad})


def test_the_command_applies_it_and_refuses_a_bad_choice_in_one_line() -> None:
    code = ("import os, sys; sys.argv = ['remus', '--version']\n"
            "from remus_app.cli import main\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\n"
            "import torch; print(os.environ['OMP_WAIT_POLICY'], os.environ['OMP_NUM_THREADS'], torch.get_num_threads())")
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT), "REMUS_THREADS": "1"}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[-3:] == ["PASSIVE", "1", "1"]
    env["REMUS_THREADS"] = "many"
    r = subprocess.run([sys.executable, "-m", "remus_app", "--version"], env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "remus: REMUS_THREADS must be auto, all or a whole number >= 1, got 'many'"], r.stderr
