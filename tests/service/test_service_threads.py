"""SPECTATOR_TORCH_THREADS holds in every thread the app runs torch on.

OpenMP keeps its thread count per thread: ``torch.set_num_threads`` in the event loop left
the worker threads (checkpoint loading, large ``/v1/rewards`` calls) at one OpenMP thread
per core. On a loaded machine their barriers crawled: a 5,000-step ``/v1/rewards`` call
took over 15 s instead of 5 ms, and a TestClient shutdown waiting for such a thread looked
hung. The count is read from OpenMP itself (torch's own ``get_num_threads`` sets it first).
"""

from __future__ import annotations

import asyncio
import ctypes
import glob
import os

import pytest
import torch
from service_helpers import AppFactory


def _openmp() -> ctypes.CDLL:
    found = glob.glob(os.path.join(os.path.dirname(torch.__file__), "lib", "libgomp*.so*"))
    if not found:
        pytest.skip("this torch build has no bundled GNU OpenMP to ask")
    return ctypes.CDLL(found[0])


def test_worker_threads_run_torch_with_the_configured_threads(make_client: AppFactory) -> None:
    omp = _openmp()
    client = make_client(torch_threads=1)
    assert client.portal is not None
    in_worker = client.portal.call(asyncio.to_thread, omp.omp_get_max_threads)
    assert in_worker == 1
