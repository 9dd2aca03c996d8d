"""OpenCL missing or broken: messages that say what to install or where the log is."""

import pytest

from sdfmesh import cli
from sdfmesh import runtime as rt
from sdfmesh.errors import DeviceError


def test_no_platform_says_what_to_install(monkeypatch, capsys, tmp_path):
    cl = rt._import_cl()

    def no_platforms():
        raise cl.LogicError("clGetPlatformIDs failed: PLATFORM_NOT_FOUND_KHR")

    monkeypatch.setattr(cl, "get_platforms", no_platforms)
    with pytest.raises(DeviceError, match="pip install pocl-binary-distribution"):
        rt.list_devices()
    assert cli.main(["devices"]) == 3
    err = capsys.readouterr().err
    assert "apt-get install pocl-opencl-icd" in err and "Traceback" not in err


@pytest.mark.device
def test_a_build_failure_names_the_saved_source_and_log(runtime):
    with pytest.raises(DeviceError) as e:
        runtime.build("__kernel void broken(__global float *x) { x[0] = undefined_thing; }")
    message = str(e.value)
    assert "failed to build" in message
    path = message.split("saved to ")[1].strip()
    saved = open(path).read()
    assert "undefined_thing" in saved and "build log" in saved
