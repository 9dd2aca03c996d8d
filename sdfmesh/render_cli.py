"""A shim, to be deleted: `sdfmesh render` moved to sdfmesh/cli/render.py (issue 15).

tests/test_render.py still imports this name; it goes when that test imports
`sdfmesh.cli.render`.  Nothing new may import it.
"""

from .cli.render import *  # noqa: F401,F403
