"""A shim, to be deleted: meshing.py was split into grid.py, memory.py and parts.py (issue 15).

Only render.py and simulate.py still import these two names from here; they move to
`from .memory import default_memory_budget, format_bytes` with the render/simulate work,
and then this file goes.  Nothing new may import it.
"""

from .memory import default_memory_budget, format_bytes  # noqa: F401  (render.py, simulate.py)
