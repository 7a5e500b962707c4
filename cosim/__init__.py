"""dip-rig's simulated plant, devices and studies."""

import rig  # noqa: F401  (first: rig.compiled must see every project module's import)
