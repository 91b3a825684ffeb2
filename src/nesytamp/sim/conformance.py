"""The twin's backend as ``nesytamp check-backend`` takes it, and where it may be moved:

    nesytamp check-backend nesytamp.sim.conformance:twin_backend --allow-motion \\
        --workspace 0.4,0.7,-0.2,0.2,0.065,0.4 --fixture 0.55,0,0.08

``WORKSPACE``: a box (world frame, m) inside the twin's own workspace over the pack
(``WorkspaceLimits.around`` the default ``PackLayout``: x 0.38-0.72, y ±0.25, z 0.06-0.48),
home (0.55, 0, 0.28) inside it. ``FIXTURE``: the centre of the cover's top face (z = 0.08 m),
57 mm from the nearest screw axis: rigid, flat, nothing else within the socket's reach.
"""

from __future__ import annotations

from nesytamp.sim.backend import MujocoBackend
from nesytamp.sim.twin import Twin

WORKSPACE = "0.4,0.7,-0.2,0.2,0.065,0.4"
FIXTURE = "0.55,0,0.08"
FACTORY = "nesytamp.sim.conformance:twin_backend"
COMMAND = (
    f"nesytamp check-backend {FACTORY} --allow-motion --workspace {WORKSPACE} --fixture {FIXTURE}"
)


def twin_backend(seed: str = "0") -> MujocoBackend:
    """A fresh twin's full backend (``MujocoBackend``: it offers ``inject_sensor_fault``):
    nominal disturbances, default pack, the arm at home at rest, clock 0; ``seed`` (a decimal
    string, as ``--backend-arg seed=K`` passes it) seeds the twin."""
    return Twin.create(seed=int(seed)).backend
