"""The OpenMM engine on a GPU platform (CUDA or OpenCL); every test skips cleanly where
neither platform is present.

Tolerances: the cross-validation ones of ``tests/test_relax.py`` (max |dx| < 1e-3 of the
spacing, |dRg2 difference| < 1e-7) in double precision, the engine's default on GPUs.
Mixed precision (float32 force kernels) is held only to what it can give: ordered,
finite, and a force tolerance at the float32 round-off floor, reported as such.
"""

import numpy as np
import openmm
import pytest

from openmm_chain.chain import make_chain
from openmm_chain.networks import make_network
from openmm_chain.relax import exact_equilibrium, relax_openmm


def _gpu_platforms():
    names = {openmm.Platform.getPlatform(i).getName()
             for i in range(openmm.Platform.getNumPlatforms())}
    return [name for name in ("CUDA", "OpenCL") if name in names]


GPUS = _gpu_platforms()
pytestmark = [pytest.mark.gpu,
              pytest.mark.skipif(not GPUS, reason="no OpenMM CUDA or OpenCL platform")]
NETWORKS = [("ws", {"k": 6, "p": 0.7}), ("sf", {"exponent": 2.5}),
            ("eh", {"hubs": 3, "p": 0.2})]


@pytest.mark.parametrize("platform", GPUS or ["CUDA"])
@pytest.mark.parametrize("name, params", NETWORKS)
def test_equilibrium_equals_exact_n2000_double(platform, name, params):
    chain = make_chain(make_network(name, 2000, rng=1, **params), 0.9, rng=2)
    state = relax_openmm(chain, platform=platform)
    assert state.platform == platform and state.precision == "double"
    exact = exact_equilibrium(chain)
    assert state.converged and state.ordered
    assert np.max(np.abs(state.x - exact.x)) < 1e-3 * chain.spacing
    assert abs(state.delta_rg2 - exact.delta_rg2) < 1e-7
    assert state.info["max_abs_yz"] == 0.0


@pytest.mark.parametrize("platform", GPUS or ["CUDA"])
def test_mixed_precision_is_ordered_at_its_own_tolerance(platform):
    chain = make_chain(make_network("ws", 2000, rng=1, k=6, p=0.7), 0.9, rng=2)
    double = relax_openmm(chain, platform=platform)
    mixed = relax_openmm(chain, platform=platform, precision="mixed")
    assert mixed.precision == "mixed" and mixed.ordered
    assert np.all(np.isfinite(mixed.x))
    assert mixed.force_tolerance > double.force_tolerance  # the float32 floor, stated
