"""``fasttok.allocator``: the training allocator setting keeps large freed blocks for reuse (fewer page faults)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

MEASURE = """
n = (64 << 20) // 8  # 64 MiB of float64: above glibc's largest dynamic mmap threshold (32 MiB)
a = np.ones(n); del a
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    a = np.ones(n); del a  # what XLA's per-step temporary buffer does
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""
PROBE = """
import resource, sys
import numpy as np
if sys.argv[1] == "on":
    from fasttok.allocator import tune_for_training
    assert tune_for_training()
""" + MEASURE


def _faults(probe: str, arm: str) -> int:
    """Minor page faults of ten 64 MiB allocate/free cycles in a fresh process running ``probe`` with ``arm``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_") and k != "FASTTOK_MALLOC_TUNE"}
    env["NUMPY_MADVISE_HUGEPAGE"] = "0"  # 4 KiB pages, as XLA's buffers get: numpy would ask for huge ones
    out = subprocess.run([sys.executable, "-c", probe, arm], env=env, capture_output=True, text=True, check=True)
    return int(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only (a no-op elsewhere)")
def test_tuned_allocator_reuses_a_freed_large_block_instead_of_faulting_it_in_again():
    off, on = _faults(PROBE, "off"), _faults(PROBE, "on")
    assert off > 10 * 10_000  # ten 64 MiB blocks mapped afresh: 16k pages each
    assert on < off / 10


def test_tuning_steps_aside_for_the_opt_out_and_for_the_users_own_malloc_settings(monkeypatch):
    from fasttok.allocator import tune_for_training

    monkeypatch.setenv("FASTTOK_MALLOC_TUNE", "0")
    assert tune_for_training() is False
    monkeypatch.delenv("FASTTOK_MALLOC_TUNE")
    monkeypatch.setenv("MALLOC_ARENA_MAX", "2")
    assert tune_for_training() is False


CLI_PROBE = """
import contextlib, io, resource, sys
import numpy as np
from fasttok_cli.app import main
with contextlib.redirect_stdout(io.StringIO()):
    if sys.argv[1] == "console":
        sys.argv = ["fasttok", "finetune", "--help"]
        main()  # as the console script runs it: argv from the process
    else:
        main(["finetune", "--help"])  # in-process, as tests and notebooks call it
""" + MEASURE


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only (a no-op elsewhere)")
def test_the_finetune_console_command_tunes_its_process_and_an_in_process_call_does_not():
    console, in_process = _faults(CLI_PROBE, "console"), _faults(CLI_PROBE, "in-process")
    assert in_process > 10 * 10_000 and console < in_process / 10
