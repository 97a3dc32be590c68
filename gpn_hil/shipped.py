"""Paths of the data and models the package ships (`gpn_hil/data/`), found with importlib.resources.

Each file was produced by the project's own command; the command, seed and checksum are recorded
in the `.json` beside it (`repertoire.json`, `gpn.json`, `flow.json`, ...).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

DATA_DIR = Path(str(resources.files("gpn_hil") / "data"))
REPERTOIRE = DATA_DIR / "repertoire.npz"
"""The QD repertoire (`gpn-hil collect`, seed 0): policies, landings, behaviour descriptors."""
GPN = DATA_DIR / "gpn.pt"
"""The paper-schedule GPN checkpoint (`gpn-hil train --model gpn`, seed 0)."""
FLOW = DATA_DIR / "flow.pt"
"""The conditional flow-matching checkpoint (`gpn-hil train --model flow`, seed 0)."""
GPN_PHYSICS = DATA_DIR / "gpn_physics.pt"
"""The GPN trained with the physics term ‖f(G(z, c)) − c‖ and a 1:1 update ratio (issue #15;
`gpn-hil train --model gpn --physics-weight 3 --generator-steps 1 --epochs 300`, seed 0)."""
GPN_PROJECTION = DATA_DIR / "gpn_projection.pt"
"""The GPN trained through the landing projection, with the physics and mode-seeking terms,
hinge loss and spectral norm (issue #15; the command and seed are in `gpn_projection.json`).
Many of its raw throws leave the joint range or swing the elbow into the torso."""
GPN_FEASIBLE = DATA_DIR / "gpn_feasible.pt"
"""The GPN trained through the landing projection with the mode-seeking term and the refiner's
range and body-clearance shortfall (`--feasibility-weight`; issue #15; the command and seed are
in `gpn_feasible.json`): the experiments' GPN."""
PLANNER_MODEL = GPN_FEASIBLE
"""The live planner's default model (`gpn-hil-planner --model`, `gpn-hil up`, the demo): the
experiments' GPN, the best measured under the planner's protocol (docs/models.md)."""
