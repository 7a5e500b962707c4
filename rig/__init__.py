"""dip-rig's controller side. Importing it first makes the compiled build of the present
sources, if there is one, the one every project module loads from (rig.compiled)."""

from rig import compiled as _compiled

_compiled.install()
