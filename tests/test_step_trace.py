"""Both envs reproduce a recording of everything they returned before their step bodies became one.

The recording (``tests/data/step_traces.npz``, made by ``python tests/step_trace.py --write``
with the code of the two step bodies per env) covers the paper's robot under every
saturation strategy, both integrators, every observation and action scale, open, closed,
random, waypoint and chosen paths, every perturbation preset, a delay alone, and the batched
env in both autoreset modes with partial resets.  On the machine that recorded it the code
reproduces it bit for bit (``python tests/step_trace.py --check --exact``); the test allows
1e-10 relative, as NumPy's SIMD sin and cos may differ in the last bit between CPUs.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import perturb_stage_cost
from step_trace import CASES, FIXTURE, compare


@pytest.fixture(scope="module")
def fixture():
    return np.load(FIXTURE)


@pytest.mark.parametrize("name", list(CASES))
def test_the_envs_reproduce_the_recording(name, fixture):
    assert compare(name, fixture, exact=False) is None


def test_a_changed_result_is_found(fixture, monkeypatch):
    """The comparison can fail: a cost off by one part in 1e8 is a mismatch."""
    perturb_stage_cost(monkeypatch, "speed", (1 + 1e-8))
    message = compare("clip", fixture, exact=False)
    assert message is not None and "differs" in message
