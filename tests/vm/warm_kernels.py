"""Compile, on the host, the numba kernels the socketcan suite runs in the VM.

Run by ``vmrun.warm_numba_cache`` with ``NUMBA_CPU_NAME=generic`` and the VM's numba cache
directory: one short end-to-end validation on python-can's virtual bus exercises the decoder,
the live pipeline's streaming smoother and the truth comparison, which is what the guest runs
over vcan0. The guest, with the same settings, then loads the machine code instead of
compiling it under emulation.
"""

from __future__ import annotations

from replay.validate import Thresholds, validate

if __name__ == "__main__":
    # Fast replay of a short drive: only the compiled code matters, not the verdict.
    validate(3.0, 5.0, seed=0, suite="standard", thresholds=Thresholds(latency_margin_s=60.0))
