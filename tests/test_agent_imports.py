"""An agent process does not load scipy: it never uses it, and it cost ~80 MB of RSS."""

import subprocess
import sys


def test_the_agent_path_imports_no_scipy():
    code = (
        "import sys; import clusterspace.services, sim.plant, sim.backend, "
        "coordinator.reference, coordinator.dynamics; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'scipy'))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert out.stdout.strip() == "[]"


def test_the_lazy_block_diag_is_scipys():
    import numpy as np

    from coordinator.dynamics import RobotParams, inertia_matrix, stacked_inertia_matrix

    r = np.array([0.0, 0.0, 0.1, 1.0, 2.0, -0.3])
    p = RobotParams()
    stacked = stacked_inertia_matrix(r, [p, p])
    assert stacked.shape == (6, 6)
    assert np.allclose(stacked[:3, :3], inertia_matrix(r[:3], p))
    assert np.allclose(stacked[3:, 3:], inertia_matrix(r[3:], p))
    assert np.all(stacked[:3, 3:] == 0.0)
