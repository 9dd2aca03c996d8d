"""The errors sdfmesh raises, and the exit code each one means on the command line.

A user's mistake is a `SceneError` or a `UsageError` (exit 2): it names the field
and the value and never shows a traceback.  A mesh that fails validation is a
`ValidationError` (exit 1).  A missing or broken OpenCL is a `DeviceError` (exit 3).
An output that cannot be written is an `OutputError` (exit 4).
"""


class SdfmeshError(Exception):
    """Base class: every error sdfmesh raises on purpose."""

    exit_code = 2


class SceneError(SdfmeshError):
    """A scene file or scene parameter is wrong.  `path` names the field."""

    def __init__(self, path: str, message: str):
        self.path = path
        self.message = message
        super().__init__(f"{path}: {message}" if path else message)


class UsageError(SdfmeshError):
    """A command-line flag or API argument is wrong, or a request cannot fit."""


class NothingToMesh(SdfmeshError):
    """The grid has no sign change: the surface is not inside the bounds."""


class NonFiniteError(SdfmeshError):
    """The SDF returned NaN or Inf at some sample."""


class ValidationError(SdfmeshError):
    """The mesh is not closed or not manifold; it was not written."""

    exit_code = 1


class DeviceError(SdfmeshError):
    """OpenCL is missing, or a program failed to build."""

    exit_code = 3


class OutputError(SdfmeshError):
    """An output file could not be written (full disk, permissions); nothing was left behind."""

    exit_code = 4
