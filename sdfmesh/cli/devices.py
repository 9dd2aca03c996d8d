"""`sdfmesh devices`: the OpenCL devices sdfmesh can use, and which one it picks."""

from __future__ import annotations


def add_parser(subparsers):
    return subparsers.add_parser("devices", help="list the OpenCL devices sdfmesh can use")


def run(args) -> int:
    from ..runtime import choose_device, list_devices

    devices = list_devices()
    chosen = choose_device(devices)
    for d in devices:
        mark = "*" if d == chosen else " "
        print(f"{mark} {d.platform_index}:{d.device_index}  {d.kind:<4} {d.name}  "
              f"[{d.platform}, {d.version}]  {d.compute_units} units, "
              f"{d.global_memory / 2 ** 30:.1f} GiB, double: {'yes' if d.double else 'no'}")
    print("* = used; choose another with SDFMESH_DEVICE=PLATFORM:DEVICE or a part of its name")
    return 0
