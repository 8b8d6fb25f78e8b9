"""Root conftest: applies to the doctests in srtorch/ as well as to tests/.

Docstring examples use ``torch.rand`` without a generator for brevity; seeding the global
generator before every test makes them deterministic (never flaky). Library code never
relies on it: its randomness is always an explicit ``generator`` argument.
"""

import pytest
import torch


@pytest.fixture(autouse=True)
def _seed_global_rng():
    torch.manual_seed(0)
