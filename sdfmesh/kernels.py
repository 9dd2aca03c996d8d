"""Where the OpenCL sources live.

The wheel carries the top-level `kernels/` folder as `sdfmesh/kernels/` (see
pyproject.toml).  A source checkout used without installing falls back to the
top-level folder, so both layouts work; tests/test_packaging.py checks that an
installed package reads its own copy.
"""

from functools import lru_cache
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


@lru_cache(maxsize=1)
def kernel_dir() -> Path:
    for candidate in (_PACKAGE / "kernels", _PACKAGE.parent / "kernels"):
        if (candidate / "prelude.cl").is_file():
            return candidate
    raise FileNotFoundError(
        f"sdfmesh's OpenCL sources are missing: looked in {_PACKAGE / 'kernels'} and "
        f"{_PACKAGE.parent / 'kernels'}; reinstall sdfmesh")


@lru_cache(maxsize=None)
def read_kernel(name: str) -> str:
    return (kernel_dir() / name).read_text()
